"""PFH-SVM: the fast decision function (float32 kernel, float64 sums) against scikit-learn, save/load, fitting."""

import numpy as np
import pytest
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from peduncle.config import SvmConfig
from peduncle.models.svm import SvmModel, balanced_sample, fit_svm


def _points(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """36-dim features like HSV (0..1) + FPFH (0..100), labels 1 (peduncle) / 2 (not)."""
    rng = np.random.default_rng(seed)
    y = np.where(rng.random(n) < 0.2, 1, 2).astype(np.uint8)
    hsv = rng.random((n, 3)) * 0.5 + (y == 1)[:, None] * np.array([0.1, 0.3, 0.0])
    fpfh = rng.gamma(2.0, 3.0, (n, 33)) + (y == 1)[:, None] * np.linspace(0, 4, 33)
    return np.concatenate([hsv, fpfh], 1).astype(np.float32), y


@pytest.fixture(scope="module")
def sklearn_model():
    x, y = _points(1500)
    scaler = StandardScaler().fit(x)
    svc = SVC(kernel="rbf", C=10.0, gamma=0.05).fit(scaler.transform(x), (y == 1).astype(int))
    return svc, scaler


def test_fast_decision_function_matches_sklearn(sklearn_model):
    svc, scaler = sklearn_model
    model = SvmModel.from_sklearn(svc, scaler)
    x, _ = _points(5000, seed=1)
    ref = svc.decision_function(scaler.transform(x))
    for batch in (4096, 777):
        fast = model.decision_function(x, batch=batch)
        assert fast.shape == ref.shape and np.abs(fast - ref).max() < 1e-5
    assert np.abs(model.decision_function(x, threads=1) - ref).max() < 1e-5


def test_gamma_scale_is_taken_as_fitted():
    x, y = _points(400, seed=2)
    scaler = StandardScaler().fit(x)
    svc = SVC(kernel="rbf", gamma="scale").fit(scaler.transform(x), (y == 1).astype(int))
    model = SvmModel.from_sklearn(svc, scaler)
    assert np.allclose(
        model.decision_function(x), svc.decision_function(scaler.transform(x)), atol=1e-5
    )


def test_save_load_round_trip_is_exact(sklearn_model, tmp_path):
    model = SvmModel.from_sklearn(*sklearn_model)
    model.save(tmp_path)
    loaded = SvmModel.load(tmp_path)
    x, _ = _points(3000, seed=3)
    assert np.array_equal(model.decision_function(x), loaded.decision_function(x))
    with np.load(tmp_path / "svm.npz", allow_pickle=False) as z:  # plain arrays, no pickle
        assert {k: z[k].dtype.kind for k in z.files} == {
            "support_vectors": "f",
            "dual_coef": "f",
            "intercept": "f",
            "gamma": "f",
            "mean": "f",
            "scale": "f",
        }


def test_balanced_sample():
    labels = np.array([0] * 50 + [1] * 10 + [2] * 100)
    idx = balanced_sample(labels, 30, np.random.default_rng(0))
    assert (
        (labels[idx] == 1).sum() == 10 and (labels[idx] == 2).sum() == 10 and 0 not in labels[idx]
    )
    idx = balanced_sample(labels, 5, np.random.default_rng(0))
    assert len(idx) == 10 and len(set(idx)) == 10
    with pytest.raises(ValueError, match="both classes"):
        balanced_sample(np.array([0, 2, 2]), 5, np.random.default_rng(0))


def test_fit_svm_picks_from_the_grid_and_ignores_unlabelled():
    x, y = _points(3000, seed=4)
    y = y.copy()
    y[:500] = 0  # unlabelled points: never sampled
    cfg = SvmConfig(
        c_grid=(1.0, 10.0),
        gamma_grid=(0.01, 0.1),
        cv_folds=3,
        cv_sample_per_class=120,
        sample_per_class=300,
        threads=1,
    )
    fit = fit_svm(x, y, cfg, seed=0)
    assert fit.best_params["C"] in cfg.c_grid and fit.best_params["gamma"] in cfg.gamma_grid
    assert len(fit.cv_results) == 4 and 0 < fit.cv_score <= 1
    assert fit.sample_size == 2 * min(300, int((y == 1).sum()))
    scores = fit.model.decision_function(x[500:])
    ref = fit.svc.decision_function(fit.scaler.transform(x[500:]))
    assert np.abs(scores - ref).max() < 1e-5
    # separable enough: peduncle points score higher on average
    assert scores[y[500:] == 1].mean() > scores[y[500:] == 2].mean()
    again = fit_svm(x, y, cfg, seed=0)
    assert np.array_equal(again.model.support_vectors, fit.model.support_vectors)
