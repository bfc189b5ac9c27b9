"""Model scoring speed, each beside its baseline on the same inputs, in the same run.

- MiniInception: the dense mode (one forward pass per crop, `engine.score_crops`) in
  working-size pixels/s, beside the patch-by-patch baseline (one receptive-field patch per
  pixel, the original deployment) on a sample of pixels of the same crops. Crops are RoI-sized
  random images (the cost depends on neither the pixels nor the weights); the network is the
  small model trained by `common.trained`.
- Physical limit: the achieved GFLOP/s of the dense forward passes (FLOPs counted from the
  layer shapes) beside the machine's fp32 peak, a large square matmul timed in the same run
  (best of its repeats: a peak is the most the machine gives).
- Options: bf16 autocast, `torch.compile` (inductor) and both, each beside fp32 eager through
  the same scoring loop, with the largest score difference from fp32 on the trained model's
  scores of real simulated RoI crops. A faster mode is usable only if its scores stay within
  SCORE_TOLERANCE of fp32.
- PFH-SVM: the fast exact decision function (torch, float64 blocks) in points/s, beside
  scikit-learn's own ``SVC.decision_function`` on the same points and the same fitted model,
  with the largest difference between the two.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from peduncle import build as B
from peduncle import detect as D
from peduncle.config import MiniInceptionConfig, SvmConfig
from peduncle.models import engine as E
from peduncle.models.miniinception import GEOMETRY, conv_flops, fold_batchnorm
from peduncle.models.svm import SvmModel

from .common import Record, median_spread, repeat_times, timed, trained

# one step of the 50-threshold PR grid (1/49): within it, no threshold's decisions can move by
# more than one grid step
SCORE_TOLERANCE = 0.02


def _crops(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    sizes = rng.integers(60, 180, (n, 2))  # RoI sizes seen in the simulated close-ups
    return [rng.integers(0, 256, (int(h), int(w), 3), np.uint8) for h, w in sizes]


def matmul_peak_gflops(n: int = 2048, repeats: int = 5, dtype=torch.float32) -> float:
    """The machine's peak as torch reaches it: a large square matmul, GFLOP/s (best repeat)."""
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    return 2 * n**3 / min(repeat_times(lambda: a @ b, repeats=repeats)) / 1e9


@torch.no_grad()
def _dense(net, crops: list[np.ndarray], cfg: MiniInceptionConfig, bf16: bool) -> list:
    """`engine.score_crops` with a prepared network (fused, maybe compiled), the last batch
    padded to full size so a compiled network sees one input shape."""
    out, size, n = [], cfg.working_size, cfg.score_batch
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        for i in range(0, len(crops), n):
            batch = crops[i : i + n]
            padded = batch + [batch[-1]] * (n - len(batch))
            x = E.normalise(np.stack([E.to_working(c, size) for c in padded]))
            s = E.score_from_logits(E.dense_logits(net, x).float()).numpy()
            out += [E.to_crop_size(s[j], c.shape[:2]) for j, c in enumerate(batch)]
    return out


def _difference(ref: list[np.ndarray], other: list[np.ndarray], threshold: float) -> dict:
    d = np.concatenate([np.abs(a - b).ravel() for a, b in zip(ref, other, strict=True)])
    flips = sum(
        int(((a >= threshold) != (b >= threshold)).sum()) for a, b in zip(ref, other, strict=True)
    )
    return {
        "max_abs_score_difference": float(d.max()),
        "p999_abs_score_difference": float(np.quantile(d, 0.999)),
        "decisions_flipped_at_operating_threshold": flips / d.size,
        "score_tolerance": SCORE_TOLERANCE,
        "within_tolerance": bool(d.max() <= SCORE_TOLERANCE),
        "compared_on": f"{len(ref)} simulated RoI crops, {d.size} pixels, trained model",
        "caveat": "the benchmark's model is trained 1 epoch on a tiny trip and scores near a "
        "constant, which understates the difference of a fully trained model (bf16 on the "
        "demo's miniinception-all: 0.0094, see docs/benchmarks.md)",
    }


def _options(net, crops, real, cfg, repeats: int, threshold: float):
    """bf16, torch.compile and both, beside fp32 eager through the same loop: their records,
    and the modes that do not work here with their error."""
    base_times = repeat_times(lambda: _dense(net, crops, cfg, False), repeats=repeats)
    base_s, base_spread = median_spread(base_times)
    ref = _dense(net, real, cfg, False)
    px = len(crops) * cfg.working_size**2
    records, unavailable = [], {}
    for name, compiled, bf16 in (
        ("bf16", False, True),
        ("compiled", True, False),
        ("bf16_compiled", True, True),
    ):
        notes = {"mode": name, "fp32_eager_spread": base_spread, "used_by_default": False}
        run_net = net
        if compiled:
            try:
                torch._dynamo.reset()
                run_net = torch.compile(net, dynamic=False)
                t0 = time.perf_counter()
                _dense(run_net, crops[: cfg.score_batch], cfg, bf16)
                notes["compile_seconds"] = time.perf_counter() - t0
            except Exception as exc:  # noqa: BLE001 - a mode that does not work is a finding
                unavailable[name] = f"{type(exc).__name__}: {exc}"[:500]
                continue
        s, spread = timed(lambda n=run_net, b=bf16: _dense(n, crops, cfg, b), repeats=repeats)
        notes.update(_difference(ref, _dense(run_net, real, cfg, bf16), threshold))
        notes["works"] = True
        records.append(
            Record(
                f"models.miniinception_dense_{name}",
                px / s,
                "px/s",
                baseline=px / base_s,
                baseline_name="fp32 eager",
                spread=spread,
                runs=repeats,
                notes=notes,
            )
        )
    torch._dynamo.reset()
    return records, unavailable


def _cnn(quick: bool) -> list[Record]:
    tr = trained(quick)
    loaded = D.load_model(tr.storage, tr.cnn)
    model, cfg = loaded.model.eval(), loaded.cfg
    threshold = D.operating_threshold(loaded, tr.cfg)
    crops = _crops(4 if quick else 32)
    real = [B.decode_colour(r["colour_crop"]) for r in tr.storage.read("rois").to_pylist()]
    real = real[: 8 if quick else 64]
    per_crop = 16 if quick else 128  # baseline patches per crop (all 16384 would take minutes)
    size = cfg.working_size
    rng = np.random.default_rng(1)
    pixels = [rng.integers(0, size, (per_crop, 2)) for _ in crops]
    xs = [E.normalise(E.to_working(c, size)[None])[0] for c in crops]
    repeats = 2 if quick else 3
    padded = size + sum(GEOMETRY.padding(size))
    fused = fold_batchnorm(model)  # what score_crops runs; the baseline gets the same network
    flops_per_crop = conv_flops(fused, padded, padded)
    with E.torch_threads(cfg.threads, deterministic=False):
        peak = matmul_peak_gflops(2048, repeats=3 if quick else 5)
        peak_bf16 = matmul_peak_gflops(2048, repeats=3 if quick else 5, dtype=torch.bfloat16)
        dense_s, dense_spread = timed(lambda: E.score_crops(model, crops, cfg), repeats=repeats)

        def patches() -> None:
            for x, p in zip(xs, pixels, strict=True):
                E.patch_logits(fused, x, p, cfg.patch_batch)

        patch_s, patch_spread = timed(patches, repeats=repeats, warmup=0 if quick else 1)
        options, unavailable = _options(fused, crops, real, cfg, repeats, threshold)
    dense_px = len(crops) * size * size / dense_s
    patch_px = len(crops) * per_crop / patch_s
    crop_px = sum(c.shape[0] * c.shape[1] for c in crops) / dense_s
    achieved = len(crops) * flops_per_crop / dense_s / 1e9
    for r in options:
        if r.notes["mode"].startswith("bf16"):
            r.notes["achieved_gflops"] = achieved * r.figure / dense_px
            r.notes["bf16_matmul_peak_gflops"] = peak_bf16
    return [
        Record(
            "models.miniinception_dense",
            dense_px,
            "px/s",
            baseline=patch_px,
            baseline_name="patch-by-patch",
            spread=dense_spread,
            runs=repeats,
            notes={
                "unit_is": "working-size pixels (crops resized to working_size^2) per second",
                "crops": len(crops),
                "working_size": size,
                "crop_pixels_per_s": crop_px,
                "crops_per_s": len(crops) / dense_s,
                "patches_timed": len(crops) * per_crop,
                "baseline_spread": patch_spread,
                "threads": cfg.threads,
                "torch_threads": torch.get_num_threads(),
                "options_not_working_here": unavailable,
            },
        ),
        Record(
            "models.miniinception_gflops",
            achieved,
            "GFLOP/s",
            baseline=peak,
            baseline_name="fp32 matmul peak",
            spread=dense_spread,
            runs=repeats,
            notes={
                "gflop_per_crop": flops_per_crop / 1e9,
                "padded_input": padded,
                "counted": "2 x multiply-adds of the convolutions, from the layer shapes",
                "peak_is": "2048^2 fp32 matmul, best of its repeats, same threads",
                "bf16_matmul_peak_gflops": peak_bf16,
            },
        ),
        *options,
    ]


def _features(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """36-dim HSV (0..1) + FPFH-like (0..100) features, two overlapping classes."""
    y = rng.random(n) < 0.5
    hsv = rng.random((n, 3)) * 0.6 + y[:, None] * np.array([0.1, 0.2, 0.0])
    fpfh = rng.gamma(2.0, 3.0, (n, 33)) + y[:, None] * np.linspace(0, 3, 33)
    return np.concatenate([hsv, fpfh], 1), y.astype(int)


def _svm(quick: bool) -> list[Record]:
    cfg = SvmConfig()
    rng = np.random.default_rng(0)
    x, y = _features(2 * (500 if quick else cfg.sample_per_class), rng)
    scaler = StandardScaler().fit(x)
    svc = SVC(kernel="rbf", C=10.0, gamma=0.03).fit(scaler.transform(x), y)
    model = SvmModel.from_sklearn(svc, scaler)
    pts, _ = _features(5_000 if quick else 50_000, rng)
    repeats = 2 if quick else 3
    fast_s, fast_spread = timed(
        lambda: model.decision_function(pts, cfg.score_batch, cfg.threads), repeats=repeats
    )
    one_s, _ = timed(lambda: model.decision_function(pts, cfg.score_batch, 1), repeats=repeats)
    sk_s, sk_spread = timed(
        lambda: svc.decision_function(scaler.transform(pts)), repeats=repeats, warmup=0
    )
    diff = float(
        np.abs(
            model.decision_function(pts, cfg.score_batch)
            - svc.decision_function(scaler.transform(pts))
        ).max()
    )
    return [
        Record(
            "models.svm_fast_decision",
            len(pts) / fast_s,
            "points/s",
            baseline=len(pts) / sk_s,
            baseline_name="sklearn decision_function",
            spread=max(fast_spread, sk_spread),
            runs=repeats,
            notes={
                "points": len(pts),
                "support_vectors": int(len(model.support_vectors)),
                "threads": cfg.threads,
                "points_per_s_1_thread": len(pts) / one_s,
                "max_abs_difference": diff,
            },
        )
    ]


def run(quick: bool = False) -> list[Record]:
    return _cnn(quick) + _svm(quick)
