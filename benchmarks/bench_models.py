"""Model scoring speed, each beside its baseline on the same inputs.

- MiniInception: the dense mode (one forward pass per crop) in working-size pixels/s, beside
  the patch-by-patch baseline (one receptive-field patch per pixel, the original deployment) on
  a sample of pixels of the same crops. Crops are RoI-sized random images (the cost does not
  depend on the pixels or the weights).
- PFH-SVM: the fast exact decision function (torch, float64 blocks) in points/s, beside
  scikit-learn's own ``SVC.decision_function`` on the same points and the same fitted model,
  with the largest difference between the two.
"""

from __future__ import annotations

import numpy as np
import torch
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from peduncle.config import MiniInceptionConfig, SvmConfig
from peduncle.models import engine as E
from peduncle.models.miniinception import GEOMETRY, conv_flops, fold_batchnorm
from peduncle.models.svm import SvmModel

from .common import Record, timed


def _crops(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    sizes = rng.integers(60, 180, (n, 2))  # RoI sizes seen in the simulated close-ups
    return [rng.integers(0, 256, (int(h), int(w), 3), np.uint8) for h, w in sizes]


def matmul_peak_gflops(n: int = 2048, repeats: int = 3) -> float:
    """The machine's fp32 peak as torch reaches it: a large square matmul, GFLOP/s."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    s, _ = timed(lambda: a @ b, repeats=repeats)
    return 2 * n**3 / s / 1e9


def _cnn(quick: bool) -> list[Record]:
    cfg = MiniInceptionConfig()
    crops = _crops(4 if quick else 32)
    per_crop = 16 if quick else 128  # baseline patches per crop (all 16384 would take minutes)
    model = E.new_model(0).eval()
    size = cfg.working_size
    rng = np.random.default_rng(1)
    pixels = [rng.integers(0, size, (per_crop, 2)) for _ in crops]
    xs = [E.normalise(E.to_working(c, size)[None])[0] for c in crops]
    repeats = 2 if quick else 3
    padded = size + sum(GEOMETRY.padding(size))
    flops_per_crop = conv_flops(fold_batchnorm(model), padded, padded)
    with E.torch_threads(cfg.threads, deterministic=False):
        peak = matmul_peak_gflops(1024 if quick else 2048)
        dense_s, dense_spread = timed(lambda: E.score_crops(model, crops, cfg), repeats=repeats)
        fused = fold_batchnorm(model)  # the baseline gets the same inference network

        def patches() -> None:
            for x, p in zip(xs, pixels, strict=True):
                E.patch_logits(fused, x, p, cfg.patch_batch)

        patch_s, patch_spread = timed(patches, repeats=repeats, warmup=0 if quick else 1)
        fp32 = E.score_crops(model, crops, cfg)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            bf16_s, _ = timed(lambda: E.score_crops(model, crops, cfg), repeats=repeats)
            bf16 = E.score_crops(model, crops, cfg)
    bf16_diff = max(float(np.abs(a - b).max()) for a, b in zip(fp32, bf16, strict=True))
    dense_px = len(crops) * size * size / dense_s
    patch_px = len(crops) * per_crop / patch_s
    crop_px = sum(c.shape[0] * c.shape[1] for c in crops) / dense_s
    achieved = len(crops) * flops_per_crop / dense_s / 1e9
    return [
        Record(
            "models.miniinception_dense",
            dense_px,
            "px/s",
            baseline=patch_px,
            baseline_name="patch-by-patch",
            spread=max(dense_spread, patch_spread),
            runs=repeats,
            notes={
                "unit_is": "working-size pixels (crops resized to working_size^2) per second",
                "crops": len(crops),
                "working_size": size,
                "crop_pixels_per_s": crop_px,
                "crops_per_s": len(crops) / dense_s,
                "patches_timed": len(crops) * per_crop,
                "threads": cfg.threads,
                "torch_threads": torch.get_num_threads(),
            },
        ),
        Record(
            "models.miniinception_gflops",
            achieved,
            "GFLOP/s",
            baseline=peak,
            baseline_name="fp32 matmul peak",
            runs=repeats,
            notes={
                "gflop_per_crop": flops_per_crop / 1e9,
                "padded_input": padded,
                "counted": "convolutions of the forward pass, from the layer shapes",
            },
        ),
        Record(
            "models.miniinception_dense_bf16",
            len(crops) * size * size / bf16_s,
            "px/s",
            baseline=dense_px,
            baseline_name="fp32 dense",
            runs=repeats,
            notes={
                "max_abs_score_difference": bf16_diff,
                "used_by_default": False,
                "why_not": "fp32 is the reference; bf16 scores differ by the figure above",
            },
        ),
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
