"""MiniInception: structure, receptive field, dense vs patch scores, loss, augmentation."""

import numpy as np
import pytest
import torch
from torch import nn

from peduncle import metrics as M
from peduncle.config import MiniInceptionConfig
from peduncle.models import engine as E
from peduncle.models.miniinception import (
    GEOMETRY,
    ConvBNReLU,
    Inception,
    MiniInception,
    flops,
    fold_batchnorm,
    forward_zero_padded,
    parameter_count,
)
from peduncle.models.patches import patch_logits

from .patch_reference import score_crop_patches

CFG = MiniInceptionConfig(working_size=32, batch_size=4, epochs=1)


def _randomised(seed: int = 0) -> MiniInception:
    """An eval-mode model with non-trivial batch-norm statistics."""
    m = E.new_model(seed).eval()
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, nn.BatchNorm2d):
                mod.running_mean.copy_(torch.rand(mod.num_features, generator=g) * 0.2 - 0.1)
                mod.running_var.copy_(torch.rand(mod.num_features, generator=g) + 0.5)
    return m


def test_structure_and_parameter_count():
    m = MiniInception()
    assert parameter_count(m) == 5_078_386  # "about 5.1M"
    top = list(m.children())
    convs = [c for c in top if isinstance(c, ConvBNReLU | Inception)]
    assert len(convs) == 8 and sum(isinstance(c, Inception) for c in convs) == 2
    assert isinstance(m.fc, nn.Conv2d) and m.fc.kernel_size == (3, 3) and m.fc.out_channels == 2
    inc = m.inception4
    kernels = {inc.b1[0].kernel_size, inc.b3[-1][0].kernel_size, inc.b5[-1][0].kernel_size}
    assert kernels == {(1, 1), (3, 3), (5, 5)} and isinstance(inc.bp[0], nn.MaxPool2d)


def test_receptive_field_and_stride():
    assert (GEOMETRY.receptive_field, GEOMETRY.stride) == (102, 8)
    m = _randomised()
    r = GEOMETRY.receptive_field
    x = torch.randn(1, 3, r, r)
    with torch.no_grad():
        assert m(x).shape == (1, 2, 1, 1)  # one patch -> one score
        assert m(torch.randn(1, 3, r + 8, r + 16)).shape == (1, 2, 2, 3)
        # the window is no smaller than r: one pixel less leaves no output cell
        with pytest.raises(RuntimeError):
            m(torch.randn(1, 3, r - 1, r - 1))
        x2 = x.clone()
        x2[..., r // 2, r // 2] += 5.0
        assert not torch.allclose(m(x2), m(x))
        # and a pixel just outside a cell's window does not change that cell
        wide = torch.randn(1, 3, r + 8, r)
        w2 = wide.clone()
        w2[..., r, :] += 5.0  # row r is outside cell 0's window [0, r)
        a, b = m(wide), m(w2)
        assert torch.equal(a[..., 0, :], b[..., 0, :]) and not torch.allclose(
            a[..., 1, :], b[..., 1, :]
        )


def test_dense_and_patch_scores_agree():
    m = _randomised(1)
    rgb = np.random.default_rng(0).integers(0, 256, (37, 45, 3), np.uint8)
    shape = E.working_shape(37, 45, CFG)
    assert shape == (26, 32)  # "fit": the aspect kept, the longer side shrunk to 32
    x = E.normalise(E.to_working(rgb, shape)[None])
    with torch.no_grad():
        dense = E.dense_logits(m, x)[0]
    # grid pixels: the patch of the pixel gives the dense pass's logits
    rows, cols = (np.arange(GEOMETRY.grid(n)) * 8 + 4 for n in shape)
    rows = rows[rows < shape[0]]
    px = np.array([(y, c) for y in rows for c in cols])
    patch = patch_logits(m, x[0], px, batch=7)
    assert torch.allclose(patch, dense[:, px[:, 0], px[:, 1]].T, atol=1e-5)
    # whole crop maps: patch mode on the grid, interpolated the same way, equals dense mode
    d = E.score_crops(m, [rgb], CFG)[0]
    p = score_crop_patches(m, rgb, CFG, stride=8)
    assert d.shape == p.shape == (37, 45) and np.abs(d - p).max() < 1e-5
    # the original per-pixel deployment (one patch per pixel) agrees at the grid pixels
    small = MiniInceptionConfig(working_size=16, patch_batch=128)
    crop = rgb[:16, :16]  # crop size = working size: no resampling in between
    full = score_crop_patches(m, crop, small)
    dense = E.score_crops(m, [crop], small)[0]
    grid = np.ix_([4, 12], [4, 12])
    assert full.shape == (16, 16) and np.abs(full[grid] - dense[grid]).max() < 1e-5


def test_interpolation_is_exact_at_grid_pixels():
    a = E.interp_matrix(32).numpy()
    assert np.allclose(a.sum(1), 1)
    for i, y in enumerate(np.arange(4) * 8 + 4):
        assert a[y, i] == 1.0 and a[y].sum() == 1.0


def test_ignore_index_really_ignores():
    torch.manual_seed(0)
    target = torch.randint(0, 2, (2, 16, 16), dtype=torch.uint8)
    target[:, 4:9, 2:12] = E.IGNORE
    target[1, :, :3] = E.IGNORE
    ignored = target == E.IGNORE
    weights = torch.tensor([0.6, 3.0])
    logits = torch.randn(2, 2, 16, 16, requires_grad=True)
    loss = E.loss_fn(logits, target, weights)
    (grad,) = torch.autograd.grad(loss, logits)
    changed = logits.detach().clone().permute(0, 2, 3, 1)
    changed[ignored] = torch.randn(int(ignored.sum()), 2) * 100
    changed = changed.permute(0, 3, 1, 2).contiguous().requires_grad_(True)
    loss2 = E.loss_fn(changed, target, weights)
    (grad2,) = torch.autograd.grad(loss2, changed)
    assert torch.equal(loss, loss2) and torch.equal(grad, grad2)
    assert torch.all(grad.permute(0, 2, 3, 1)[ignored] == 0)
    # through the network: outputs changed only where unlabelled leave the weights' gradient
    m = E.new_model(0)
    x = torch.randn(2, 3, 16, 16)
    out = E.dense_logits(m, x)
    mask = ignored[:, None].expand_as(out)
    grads = []
    for noise in (0.0, 50.0):
        m.zero_grad()
        out = E.dense_logits(m, x)
        out = torch.where(mask, out + noise, out)
        E.loss_fn(out, target, weights).backward()
        grads.append([p.grad.clone() for p in m.parameters()])
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(*grads, strict=True))


def test_labels_to_target():
    labels = np.array([[0, 1], [2, 1]], np.uint8)
    t = E.target_from_labels(labels, (2, 2))
    assert t.tolist() == [[E.IGNORE, 1], [0, 1]]


def test_augmentation_is_seeded_and_moves_labels_with_the_image():
    rng = np.random.default_rng(0)
    img = np.zeros((32, 32, 3), np.uint8)
    img[:, :, 0] = rng.integers(0, 256, (32, 32))
    target = np.zeros((32, 32), np.uint8)
    target[8:20, 5:9] = 1
    img[8:20, 5:9, 1] = 255  # the labelled pixels are marked in the green channel
    cfg = MiniInceptionConfig(brightness=0, contrast=0, saturation=0, hue_shift=0, flip_prob=1.0)
    a = E.augment(img, target, cfg, np.random.default_rng(5))
    b = E.augment(img, target, cfg, np.random.default_rng(5))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    out_img, out_t = a
    pos, marked = out_t == 1, out_img[..., 1] > 128
    assert pos.sum() > 20 and not np.array_equal(out_t, target)  # it moved
    assert (pos & marked).sum() / (pos | marked).sum() > 0.7  # the label moved with its pixels
    assert set(np.unique(out_t)) <= {0, 1, E.IGNORE}
    # colour jitter changes colours, not labels
    jitter = E.augment(
        img,
        target,
        MiniInceptionConfig(rotation_deg=0, scale=0, flip_prob=0),
        np.random.default_rng(1),
    )
    assert np.array_equal(jitter[1], target)


def _tiny_set(n: int = 4, size: int = 32, seed: int = 0) -> list[E.Sample]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        img = rng.integers(60, 120, (size, size, 3), np.uint8)
        lab = np.full((size, size), 2, np.uint8)
        c = int(rng.integers(8, size - 8))
        img[2:14, c - 2 : c + 2] = (40, 200, 60)
        lab[2:14, c - 2 : c + 2] = 1
        lab[2:14, c - 4 : c - 2] = 0  # an unlabelled ring on one side
        out.append(E.make_sample(img, lab, MiniInceptionConfig(working_size=size), keep_crop=True))
    return out


def test_a_few_steps_lower_the_loss():
    samples = _tiny_set(2)
    cfg = MiniInceptionConfig(working_size=32, batch_size=2, lr=1e-3)
    with E.torch_threads(2):
        m = E.new_model(0)
        w = E.class_weights(samples, cfg)
        opt = torch.optim.Adam(m.parameters(), lr=1e-3)
        losses = []
        for _ in range(6):
            losses += E.train_epoch(
                m, opt, samples, w, cfg, np.random.default_rng(0), augmentation=False
            )
    assert losses[-1] < 0.5 * losses[0]


def test_class_weights_balance_pixels():
    samples = _tiny_set()
    w = E.class_weights(samples, MiniInceptionConfig(class_weighting="balanced")).numpy()
    pos = sum(int((s.target == 1).sum()) for s in samples)
    neg = sum(int((s.target == 0).sum()) for s in samples)
    assert w[1] > w[0] and w[1] * pos == pytest.approx(w[0] * neg, rel=1e-5)
    assert E.class_weights(samples, MiniInceptionConfig(class_weighting="none")).tolist() == [1, 1]


def test_fit_is_deterministic_and_keeps_the_best_epoch(tmp_path):
    samples = _tiny_set(2)
    cfg = MiniInceptionConfig(working_size=32, batch_size=1, epochs=2)
    runs = [
        E.fit(samples, samples[:2], cfg, seed=3, checkpoint_dir=tmp_path / str(i)) for i in range(2)
    ]
    a, b = (r.model.state_dict() for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert runs[0].step_losses == runs[1].step_losses and len(runs[0].history) == 2
    best = max(runs[0].history, key=lambda h: h.validation["f1"])
    assert runs[0].validation["f1"] == best.validation["f1"]
    saved = torch.load(tmp_path / "0" / "best.pt", weights_only=True)
    assert all(torch.equal(saved[k], a[k]) for k in a)


def test_pr_summary_matches_sklearn():
    from sklearn.metrics import average_precision_score, precision_recall_curve

    rng = np.random.default_rng(0)
    labels = rng.choice([0, 1, 2], 2000, p=[0.2, 0.1, 0.7])
    scores = rng.random(2000).round(2) + (labels == 1) * 0.3
    s = M.pr_summary(scores, labels)
    keep = labels > 0
    p, r, _ = precision_recall_curve(labels[keep] == 1, scores[keep])
    f1 = np.max(2 * p * r / np.maximum(p + r, 1e-12))
    assert s["f1"] == pytest.approx(f1)
    assert s["ap"] == pytest.approx(average_precision_score(labels[keep] == 1, scores[keep]))
    assert s["positives"] == int((labels == 1).sum())


def test_sqrt_class_weights():
    samples = _tiny_set()
    b = E.class_weights(samples, MiniInceptionConfig(class_weighting="balanced")).numpy()
    s = E.class_weights(samples, MiniInceptionConfig()).numpy()  # sqrt: the default
    assert np.allclose(s, np.sqrt(b))
    with pytest.raises(ValueError, match="class_weighting"):
        MiniInceptionConfig(class_weighting="focal")


def test_folded_batchnorm_is_the_same_function():
    m = _randomised(3)
    x = E.pad_dense(
        E.normalise(np.random.default_rng(0).integers(0, 256, (2, 32, 32, 3), np.uint8))
    )
    fused = fold_batchnorm(m)
    assert not any(isinstance(mod, nn.BatchNorm2d) for mod in fused.modules())
    assert any(isinstance(mod, nn.BatchNorm2d) for mod in m.modules())  # the original is kept
    with torch.no_grad():
        torch.testing.assert_close(fused(x), m(x), rtol=1e-4, atol=1e-4)


def test_flops_counts_what_runs():
    net = nn.Sequential(nn.Conv2d(3, 8, 3), nn.Conv2d(8, 2, 1))
    # 3x3x3 MACs on a 8x8 output x 8 channels, then 8 MACs on 8x8 x 2 channels
    assert flops(lambda: net(torch.zeros(1, 3, 10, 10))) == 2 * (8 * 8 * 8 * 27 + 8 * 8 * 2 * 8)
    fused = fold_batchnorm(MiniInception())
    plain = flops(lambda: fused(torch.zeros(1, 3, 222, 222)))
    assert plain > 5e9  # about 5.9 GFLOP for a padded 128 px crop
    # the padding-skipping pass does a quarter less for a 128 px crop, more for smaller ones
    assert flops(lambda: forward_zero_padded(fused, torch.zeros(1, 3, 128, 128))) < 0.8 * plain


def test_working_shape_fit_never_upsamples_and_stretch_is_square():
    fit = MiniInceptionConfig(working_size=128)
    assert E.working_shape(60, 90, fit) == (60, 90)  # small crops keep their own pixels
    assert E.working_shape(256, 128, fit) == (128, 64)  # large ones shrink, aspect kept
    assert E.working_shape(1, 500, fit) == (1, 128)
    stretch = MiniInceptionConfig(working_size=128, resize="stretch")
    assert E.working_shape(60, 90, stretch) == (128, 128)
    with pytest.raises(ValueError, match="resize"):
        MiniInceptionConfig(resize="pad")


def test_a_canvas_of_mixed_sizes_scores_each_image_as_alone():
    m = fold_batchnorm(_randomised(2))
    rng = np.random.default_rng(3)
    images = [rng.integers(0, 256, (h, w, 3), np.uint8) for h, w in [(21, 30), (9, 16), (33, 8)]]
    with torch.no_grad():
        for quantum in (8, 32):  # training's canvases, scoring's
            x = E.canvas(images, quantum)
            assert x.shape[-2:] == (quantum * -(-33 // quantum), quantum * -(-30 // quantum))
            grid = m(E.pad_dense(x))
            for b, im in enumerate(images):
                alone = E.dense_logits(m, E.normalise(im[None]))
                together = E.upsample(grid[b : b + 1], *im.shape[:2])
                assert torch.allclose(alone, together, atol=1e-5)
    with pytest.raises(ValueError, match="multiple of the stride"):
        E.canvas(images, 12)


def test_score_crops_batches_by_size_and_keeps_the_order():
    m = _randomised(4)
    rng = np.random.default_rng(5)
    sizes = [(20, 20), (41, 17), (19, 23), (20, 20), (60, 30)]  # (20, 20) and (19, 23) share
    crops = [rng.integers(0, 256, (*s, 3), np.uint8) for s in sizes]
    cfg = MiniInceptionConfig(working_size=32, score_batch=3)
    together = E.score_crops(m, crops, cfg)
    alone = [E.score_crops(m, [c], cfg)[0] for c in crops]
    for c, a, t in zip(crops, alone, together, strict=True):
        assert a.shape == t.shape == c.shape[:2] and np.abs(a - t).max() < 1e-5


@pytest.mark.parametrize("shape", [(2, 32, 32), (1, 21, 45), (1, 5, 9), (3, 8, 200)])
def test_zero_padded_forward_equals_the_plain_pass(shape):
    """The fast pass skips the padding's interior: same logits as the network on the padded
    batch, for crops smaller and larger than the receptive field, square or not."""
    b, h, w = shape
    net = fold_batchnorm(_randomised(6))
    x = torch.randn(b, 3, h, w, generator=torch.Generator().manual_seed(h))
    with torch.no_grad():
        plain = net(E.pad_dense(x))
    fast = forward_zero_padded(net, x)
    assert fast.shape == plain.shape == (b, 2, GEOMETRY.grid(h), GEOMETRY.grid(w))
    assert torch.allclose(fast, plain, atol=1e-5, rtol=1e-4)


def test_bf16_scoring_is_an_option_close_to_fp32():
    m = _randomised(7)
    crops = [
        np.random.default_rng(i).integers(0, 256, (30 + 7 * i, 40, 3), np.uint8) for i in range(3)
    ]
    fp32 = E.score_crops(m, crops, CFG)
    bf16 = E.score_crops(m, crops, CFG, bf16=True)
    assert all(a.dtype == b.dtype == np.float32 for a, b in zip(fp32, bf16, strict=True))
    assert max(float(np.abs(a - b).max()) for a, b in zip(fp32, bf16, strict=True)) < 0.02


def test_training_precision_is_bf16_only_where_the_cpu_has_it(monkeypatch):
    # bf16 emulated (no AMX / AVX512-BF16) made each training step 2.4x slower than fp32
    seen = []
    real_autocast = torch.autocast

    def spy(device, dtype=None, enabled=True, **kw):
        seen.append(enabled)
        return real_autocast(device, dtype=dtype, enabled=enabled, **kw)

    monkeypatch.setattr(E.torch, "autocast", spy)
    samples = _tiny_set(2)
    for native in (False, True):
        monkeypatch.setattr(E, "native_bf16", lambda native=native: native)
        for forced, expected in ((None, native), (True, True), (False, False)):
            cfg = MiniInceptionConfig(working_size=32, batch_size=2, epochs=1, bf16=forced)
            seen.clear()
            fitted = E.fit(samples, [], cfg, seed=0)
            assert set(seen) == {expected}
            assert fitted.precision == ("bf16" if expected else "fp32")
    with pytest.raises(ValueError, match="miniinception.bf16"):
        MiniInceptionConfig(bf16="yes")


def test_scoring_precision_is_bf16_only_where_native_and_checked(monkeypatch):
    passed, failed = {"within_tolerance": True}, {"within_tolerance": False}
    for native in (False, True):
        monkeypatch.setattr(E, "native_bf16", lambda native=native: native)
        auto = MiniInceptionConfig()
        assert E.score_in_bf16(auto, passed) is native
        assert E.score_in_bf16(auto, failed) is False
        assert E.score_in_bf16(auto, None) is False  # a model trained before the check
        assert E.score_in_bf16(MiniInceptionConfig(score_bf16=True), failed) is True
        assert E.score_in_bf16(MiniInceptionConfig(score_bf16=False), passed) is False
    with pytest.raises(ValueError, match="miniinception.score_bf16"):
        MiniInceptionConfig(score_bf16="yes")


def test_bf16_check_measures_the_largest_score_difference():
    m = _randomised(7)
    crops = [np.random.default_rng(i).integers(0, 256, (30, 40, 3), np.uint8) for i in range(2)]
    check = E.bf16_check(m, crops, CFG)
    fp32 = E.score_crops(m, crops, CFG)
    bf16 = E.score_crops(m, crops, CFG, bf16=True)
    worst = max(float(np.abs(a - b).max()) for a, b in zip(fp32, bf16, strict=True))
    assert check["max_score_difference"] == pytest.approx(worst)
    assert check["within_tolerance"] is (worst <= E.SCORE_TOLERANCE) and check["crops"] == 2
