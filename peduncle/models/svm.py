"""PFH-SVM: an RBF support vector machine on the 36 per-point features (HSV + 33-bin FPFH).

Fitting: the features are standardised; C and gamma come from a small cross-validated grid
(scikit-learn ``GridSearchCV``, average precision) on a class-balanced sample of training points,
and the final ``SVC`` is fitted on a larger balanced sample (an SVM's fit grows with the square of
its points, it cannot take every point of a trip). The score is the decision function.

Scoring: ``SvmModel`` holds the fitted model as plain arrays (support vectors, dual coefficients,
intercept, gamma, scaler mean and scale) and evaluates the *exact* decision function

    f(x) = sum_i alpha_i * exp(-gamma * |z - sv_i|^2) + b,    z = (x - mean) / scale

in blocks of points with matrix products (|z|^2 + |sv|^2 - 2 z.sv), in torch: the kernel in
float32, its weighted sum in float64, which matches scikit-learn's ``decision_function`` to
~1e-6 (float64 throughout gave ~1e-12 at 0.55x the speed) and runs several times faster.
Saved as ``.npz`` (no pickle); loading gives bit-identical scores.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from sklearn.model_selection import GridSearchCV, StratifiedKFold
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from ..config import SvmConfig

WEIGHTS_FILE = "svm.npz"


@dataclass
class SvmModel:
    support_vectors: np.ndarray  # (n_sv, 36) float64, in standardised units
    dual_coef: np.ndarray  # (n_sv,) float64
    intercept: float
    gamma: float
    mean: np.ndarray  # (36,) scaler
    scale: np.ndarray  # (36,)

    @classmethod
    def from_sklearn(cls, svc: SVC, scaler: StandardScaler) -> SvmModel:
        if list(svc.classes_) != [0, 1]:
            raise ValueError(f"expected classes [0, 1], got {list(svc.classes_)}")
        if svc.kernel != "rbf":
            raise ValueError("only the RBF kernel is supported")
        return cls(
            np.asarray(svc.support_vectors_, np.float64),
            np.asarray(svc.dual_coef_, np.float64).ravel(),
            float(svc.intercept_[0]),
            float(svc._gamma),
            np.asarray(scaler.mean_, np.float64),
            np.asarray(scaler.scale_, np.float64),
        )

    def standardise(self, features: np.ndarray) -> np.ndarray:
        return (np.asarray(features, np.float64) - self.mean) / self.scale

    def decision_function(
        self, features: np.ndarray, batch: int = 8192, threads: int | None = None
    ) -> np.ndarray:
        """RBF decision values (float64) of raw (unstandardised) features (n, 36): the kernel in
        float32 (about 1.8x faster than float64 here), its weighted sum in float64; within
        1e-5 of scikit-learn's (tested), a thousandth of a grid step on the score scale."""
        z = torch.from_numpy(np.ascontiguousarray(self.standardise(features), np.float32))
        sv = torch.from_numpy(np.ascontiguousarray(self.support_vectors, np.float32))
        alpha = torch.from_numpy(self.dual_coef)
        sv_sq = (sv * sv).sum(1)
        out = torch.empty(len(z), dtype=torch.float64)
        old = torch.get_num_threads()
        if threads:
            torch.set_num_threads(threads)
        try:
            with torch.no_grad():
                for i in range(0, len(z), batch):
                    zb = z[i : i + batch]
                    d2 = (zb * zb).sum(1, keepdim=True) + sv_sq - 2.0 * (zb @ sv.T)
                    k = torch.exp(d2.clamp_(min=0.0).mul_(-self.gamma))
                    out[i : i + batch] = k.double() @ alpha + self.intercept
        finally:
            torch.set_num_threads(old)
        return out.numpy()

    def save(self, directory: Path) -> None:
        np.savez(
            directory / WEIGHTS_FILE,
            support_vectors=self.support_vectors,
            dual_coef=self.dual_coef,
            intercept=np.float64(self.intercept),
            gamma=np.float64(self.gamma),
            mean=self.mean,
            scale=self.scale,
        )

    @classmethod
    def load(cls, directory: Path) -> SvmModel:
        with np.load(directory / WEIGHTS_FILE, allow_pickle=False) as z:
            return cls(
                z["support_vectors"],
                z["dual_coef"],
                float(z["intercept"]),
                float(z["gamma"]),
                z["mean"],
                z["scale"],
            )


def balanced_sample(labels: np.ndarray, per_class: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of up to `per_class` positives (label 1) and as many negatives (label 2)."""
    pos, neg = np.flatnonzero(labels == 1), np.flatnonzero(labels == 2)
    if len(pos) == 0 or len(neg) == 0:
        raise ValueError(
            f"the training points need both classes (got {len(pos)} peduncle, {len(neg)} not)"
        )
    n = min(per_class, len(pos), len(neg))
    return np.sort(
        np.concatenate([rng.choice(pos, n, replace=False), rng.choice(neg, n, replace=False)])
    )


@dataclass
class SvmFit:
    model: SvmModel
    svc: SVC
    scaler: StandardScaler
    best_params: dict
    cv_score: float
    cv_results: list[dict]
    sample_size: int
    seconds: float


def fit_svm(features: np.ndarray, labels: np.ndarray, cfg: SvmConfig, seed: int = 0) -> SvmFit:
    """Grid-searched RBF SVC on balanced samples of labelled points (labels 1 / 2; 0 ignored)."""
    start = time.perf_counter()
    rng = np.random.default_rng(seed)
    labels = np.asarray(labels)
    final_idx = balanced_sample(labels, cfg.sample_per_class, rng)
    x, y = np.asarray(features[final_idx], np.float64), (labels[final_idx] == 1).astype(np.int64)
    scaler = StandardScaler().fit(x)
    z = scaler.transform(x)
    # the grid search takes a smaller balanced subsample of the final sample
    per = min(cfg.cv_sample_per_class, int(y.sum()), int((1 - y).sum()))
    cv_idx = np.sort(
        np.concatenate(
            [
                rng.choice(np.flatnonzero(y == 1), per, replace=False),
                rng.choice(np.flatnonzero(y == 0), per, replace=False),
            ]
        )
    )
    folds = min(cfg.cv_folds, per)
    search = GridSearchCV(
        SVC(kernel="rbf"),
        {"C": list(cfg.c_grid), "gamma": list(cfg.gamma_grid)},
        scoring="average_precision",
        cv=StratifiedKFold(folds, shuffle=True, random_state=seed),
        n_jobs=min(cfg.threads, len(cfg.c_grid) * len(cfg.gamma_grid)),
    )
    search.fit(z[cv_idx], y[cv_idx])
    svc = SVC(kernel="rbf", **search.best_params_).fit(z, y)
    results = [
        {"C": p["C"], "gamma": p["gamma"], "average_precision": float(m)}
        for p, m in zip(
            search.cv_results_["params"], search.cv_results_["mean_test_score"], strict=True
        )
    ]
    return SvmFit(
        SvmModel.from_sklearn(svc, scaler),
        svc,
        scaler,
        {k: float(v) for k, v in search.best_params_.items()},
        float(search.best_score_),
        results,
        len(y),
        time.perf_counter() - start,
    )
