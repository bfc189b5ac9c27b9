"""Model scoring speed, each beside its baseline on the same inputs, in the same run.

- MiniInception: the dense mode (`engine.score_crops`: the padding-skipping forward pass, crops
  of one padded size batched) in RoI pixels/s (the crops' own pixels) over the RoI crops of a
  simulated trip, beside the patch-by-patch baseline (one receptive-field patch per pixel, the
  original deployment) on a sample of pixels of the same crops; the network is the small model
  trained by `common.trained` (the cost depends on neither the pixels nor the weights).
- Physical limit: the achieved GFLOP/s (the FLOPs the scoring executes, from torch's counter)
  beside the machine's fp32 peak, a large square matmul timed in the same run (best of its
  repeats: a peak is the most the machine gives).
- Own pixels: the default resize rule beside "stretch" (every crop to working_size^2, the rule
  before), same crops and network.
- Option: bf16 autocast, beside fp32 through the same scoring, with the largest score
  difference from fp32 on the same crops; usable only within SCORE_TOLERANCE of fp32.
  (`torch.compile` is not offered: it compiles once per input size, and the RoIs come in dozens
  of sizes; at one size it measured 0.9x of eager here.)
- Training: MiniInception's training step (augmentation, forward, backward, AdamW) in images
  per second over the annotated RoI crops, in the precision training uses by default
  (`engine.train_in_bf16`: bf16 where the CPU has it natively), beside the fp32 step on the
  same samples; the share of the epoch that is data preparation (augmentation) in notes.
- PFH-SVM: the fast decision function (torch: float32 kernel, float64 sums) in points/s, beside
  scikit-learn's own ``SVC.decision_function`` on the same points and the same fitted model,
  with the largest difference between the two.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from peduncle import detect as D
from peduncle.codecs import decode_colour
from peduncle.config import SvmConfig
from peduncle.datasets import ROIS
from peduncle.models import engine as E
from peduncle.models.miniinception import flops
from peduncle.models.patches import patch_logits
from peduncle.models.svm import SvmModel

from .common import Record, repeat_times, timed, trained

SCORE_TOLERANCE = E.SCORE_TOLERANCE  # a faster mode must keep the scores within it


def matmul_peak_gflops(n: int = 2048, repeats: int = 5, dtype=torch.float32) -> float:
    """The machine's peak as torch reaches it: a large square matmul, GFLOP/s (best repeat)."""
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    return 2 * n**3 / min(repeat_times(lambda: a @ b, repeats=repeats)) / 1e9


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


def _cnn(quick: bool) -> list[Record]:
    tr = trained(quick)
    loaded = D.load_model(tr.storage, tr.cnn)
    net, cfg = loaded.model, loaded.cfg  # batch norm folded at load, as detection runs it
    threshold = D.operating_thresholds(loaded, tr.cfg)[0]
    crops = [decode_colour(r["colour_crop"]) for r in tr.storage.read(ROIS).to_pylist()]
    crops = crops[: 8 if quick else 64]
    shapes = [E.working_shape(*c.shape[:2], cfg) for c in crops]
    per_crop = 16 if quick else 128  # baseline patches per crop (all of them would take minutes)
    rng = np.random.default_rng(1)
    pixels = [np.stack([rng.integers(0, n, per_crop) for n in s], 1) for s in shapes]
    xs = [E.normalise(E.to_working(c, s)[None])[0] for c, s in zip(crops, shapes, strict=True)]
    repeats = 2 if quick else 3
    roi_px = sum(c.shape[0] * c.shape[1] for c in crops)
    working_px = sum(h * w for h, w in shapes)
    executed = flops(lambda: E.score_crops(net, crops, cfg))
    with E.torch_threads(cfg.threads, deterministic=False):
        peak = matmul_peak_gflops(2048, repeats=3 if quick else 5)
        # without native bf16 (AMX, AVX512-BF16) torch emulates it: a 2048^2 matmul took 59 s
        # on an AVX2 EPYC, three of them most of CI's benchmark run; 512^2 says as much there
        bf16_n = 2048 if E.native_bf16() else 512
        peak_bf16 = matmul_peak_gflops(bf16_n, repeats=3 if quick else 5, dtype=torch.bfloat16)
        dense_s, dense_spread = timed(lambda: E.score_crops(net, crops, cfg), repeats=repeats)

        def patches() -> None:
            for x, p in zip(xs, pixels, strict=True):
                patch_logits(net, x, p, cfg.patch_batch)

        patch_s, patch_spread = timed(patches, repeats=repeats, warmup=0 if quick else 1)
        bf16_s, bf16_spread = timed(
            lambda: E.score_crops(net, crops, cfg, bf16=True), repeats=repeats
        )
        bf16_diff = _difference(
            E.score_crops(net, crops, cfg), E.score_crops(net, crops, cfg, bf16=True), threshold
        )
        stretch = dataclasses.replace(cfg, resize="stretch")
        stretch_s, stretch_spread = timed(
            lambda: E.score_crops(net, crops, stretch), repeats=repeats
        )
    achieved = executed / dense_s / 1e9
    return [
        Record(
            "models.miniinception_dense",
            roi_px / dense_s,
            "px/s",
            baseline=len(crops) * per_crop / patch_s,
            baseline_name="patch-by-patch",
            spread=dense_spread,
            runs=repeats,
            notes={
                "unit_is": "RoI pixels (the crops' own) per second",
                "crops": len(crops),
                "roi_pixels": roi_px,
                "working_pixels_per_s": working_px / dense_s,
                "working_size": cfg.working_size,
                "resize": cfg.resize,
                "crops_per_s": len(crops) / dense_s,
                "patches_timed": len(crops) * per_crop,
                "baseline_spread": patch_spread,
                "threads": cfg.threads,
                "torch_threads": torch.get_num_threads(),
                "target_px_per_s": 500000,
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
                "gflop_per_crop": executed / len(crops) / 1e9,
                "counted": "FLOPs the scoring executes (torch.utils.flop_counter): padding "
                "skipped is not counted",
                "peak_is": "2048^2 fp32 matmul, best of its repeats, same threads",
                "bf16_matmul_peak_gflops": peak_bf16,
                "bf16_matmul_size": bf16_n,
                "native_bf16": E.native_bf16(),
            },
        ),
        Record(
            "models.miniinception_dense_own_pixels",
            roi_px / dense_s,
            "px/s",
            baseline=roi_px / stretch_s,
            baseline_name="stretched to working_size^2",
            spread=dense_spread,
            runs=repeats,
            notes={
                "what": "the default resize='fit' (each crop at its own pixels, shrunk only "
                "above working_size) beside resize='stretch' (every crop enlarged or shrunk to "
                "working_size^2, the rule before), both padding-skipped; quality of the two in "
                "docs/models.md",
                "baseline_spread": stretch_spread,
            },
        ),
        Record(
            "models.miniinception_dense_bf16",
            roi_px / bf16_s,
            "px/s",
            baseline=roi_px / dense_s,
            baseline_name="fp32",
            spread=bf16_spread,
            runs=repeats,
            notes={
                "mode": "bf16",
                "used_by_default": loaded.bf16,
                "fp32_spread": dense_spread,
                "achieved_gflops": executed / bf16_s / 1e9,
                "bf16_matmul_peak_gflops": peak_bf16,
                **bf16_diff,
            },
        ),
    ]


def _training(quick: bool) -> list[Record]:
    from peduncle.detectors.miniinception import load_samples
    from peduncle.training_data import annotated_rois

    tr = trained(quick)
    cfg = tr.cfg.miniinception
    rows = annotated_rois(tr.storage, "all", cfg.include_non_target)
    samples = load_samples(tr.storage, rows, cfg, keep_crop=False)
    repeats = 1 if quick else 3
    default_bf16 = E.train_in_bf16(cfg)

    def epoch_s(bf16: bool) -> tuple[float, float]:
        c = dataclasses.replace(cfg, bf16=bf16)
        model = E.new_model(0)
        opt = torch.optim.AdamW(model.parameters(), lr=c.lr)
        weights = E.class_weights(samples, c)
        seeds = iter(range(1000))
        return timed(
            lambda: E.train_epoch(
                model, opt, samples, weights, c, np.random.default_rng(next(seeds))
            ),
            repeats=repeats,
        )

    def augment_all() -> None:
        rng = np.random.default_rng(0)
        for s in samples:
            E.augment(s.image, s.target, cfg, rng)

    with E.torch_threads(cfg.threads):
        fp32_s, fp32_spread = epoch_s(False)
        bf16_s, bf16_spread = epoch_s(True)
        augment_s, _ = timed(augment_all, repeats=repeats)
    default_s, default_spread = (bf16_s, bf16_spread) if default_bf16 else (fp32_s, fp32_spread)
    pixels = [s.image.shape[0] * s.image.shape[1] for s in samples]
    return [
        Record(
            "models.miniinception_train_images_per_s",
            len(samples) / default_s,
            "images/s",
            baseline=len(samples) / fp32_s,
            baseline_name="fp32 training step",
            spread=default_spread,
            runs=repeats,
            notes={
                "precision": "bf16" if default_bf16 else "fp32",
                "native_bf16": E.native_bf16(),
                "bf16_images_per_s": len(samples) / bf16_s,
                "fp32_spread": fp32_spread,
                "samples": len(samples),
                "batch_size": cfg.batch_size,
                "mean_working_pixels": float(np.mean(pixels)),
                "augmentation_share_of_epoch": augment_s / fp32_s,
                "threads": cfg.threads,
            },
        )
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
    return _cnn(quick) + _training(quick) + _svm(quick)
