"""Property-based tests (hypothesis): geometry, RoI clipping, metrics and PR curves on
arbitrary inputs, and the image-header size check on arbitrary bytes."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from peduncle import geometry as G
from peduncle import metrics as M
from peduncle.config import RoiConfig
from peduncle.recording import decode as D
from peduncle.roi import Box, mask_box, roi_from_pepper_box

from .damage import png_claiming

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
positive = st.floats(1.0, 2000.0, allow_nan=False)
coords = st.integers(-5000, 5000)


@FAST
@given(
    depth=hnp.arrays(
        np.float32,
        st.tuples(st.integers(1, 12), st.integers(1, 12)),
        # real depths are >= 1 mm (16UC1 millimetres); below that float32 rounding of x, y
        # (subnormals) would make the reprojection check meaningless
        elements=st.floats(-2, 0, width=32)
        | st.floats(float(np.float32(1e-3)), 20, width=32)
        | st.sampled_from([np.nan, np.inf, -np.inf, 0.0]),
    ),
    fx=positive,
    fy=positive,
    cx=finite,
    cy=finite,
)
def test_backprojection_reprojects_onto_its_pixels(depth, fx, fy, cx, cy):
    k = G.Intrinsics(fx, fy, cx, cy)
    pts, pix = G.backproject(depth, k)
    valid = np.isfinite(depth) & (depth > 0)
    assert len(pts) == len(pix) == int(valid.sum())
    assert pts.dtype == np.float32 and np.all(np.isfinite(pts))
    if len(pts):
        assert np.all(pts[:, 2] > 0)
        assert np.array_equal(pts[:, 2], depth[pix[:, 0], pix[:, 1]])
        u = pts[:, 0].astype(np.float64) * fx / pts[:, 2] + cx
        v = pts[:, 1].astype(np.float64) * fy / pts[:, 2] + cy
        scale = 1e-3 * (1 + np.abs(cx) + np.abs(cy) + pix.max())
        assert np.allclose(u, pix[:, 1], atol=scale) and np.allclose(v, pix[:, 0], atol=scale)
    mask = np.zeros(depth.shape, bool)
    assert len(G.backproject(depth, k, mask)[0]) == 0


unit = hnp.arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(
    lambda v: np.linalg.norm(v) > 1e-3
)


@FAST
@given(up=unit)
def test_horizontal_axes_are_orthonormal_with_up_last(up):
    axes = G.horizontal_axes(up)
    assert np.allclose(axes @ axes.T, np.eye(3), atol=1e-9)
    assert np.allclose(axes[2], up / np.linalg.norm(up))


@FAST
@given(
    pts=hnp.arrays(np.float64, st.tuples(st.integers(1, 30), st.just(3)), elements=finite),
    up=unit,
    h=st.floats(0.001, 1.0),
)
def test_peduncle_box_spans_the_pepper_horizontally_and_sits_on_its_top(pts, up, h):
    from peduncle.config import PeduncleBoxConfig

    box = G.peduncle_box(pts, up, PeduncleBoxConfig(h_offset_m=h))
    assert np.all(box.half_extents >= 0) and box.half_extents[2] == h
    local = (pts - box.centre) @ box.axes.T
    tol = 1e-6 * (1 + np.abs(pts).max())
    assert np.all(np.abs(local[:, :2]) <= box.half_extents[:2] + tol)  # every point fits across
    assert np.max(local[:, 2]) <= tol and np.max(local[:, 2]) >= -tol  # the top is the centre
    assert box.contains(box.centre[None])[0]


@FAST
@given(
    q=hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
        lambda q: np.linalg.norm(q) > 1e-2
    )
)
def test_quaternion_round_trip(q):
    r = D.quaternion_matrix(tuple(q))
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(r), 1)
    back = G.quaternion_from_matrix(r)
    assert np.allclose(D.quaternion_matrix(tuple(back)), r, atol=1e-7)


@FAST
@given(
    x0=coords,
    y0=coords,
    w=st.integers(-50, 3000),
    h=st.integers(-50, 3000),
    width=st.integers(0, 2000),
    height=st.integers(0, 2000),
    shift=st.floats(0, 2),
    scale=st.floats(0.1, 4),  # RoiConfig's range
)
def test_roi_is_always_inside_the_image(x0, y0, w, h, width, height, shift, scale):
    roi = roi_from_pepper_box(
        Box(x0, y0, x0 + w, y0 + h), width, height, RoiConfig(shift_up_fraction=shift, scale=scale)
    )
    assert 0 <= roi.x0 <= roi.x1 <= width and 0 <= roi.y0 <= roi.y1 <= height
    assert roi.width >= 0 and roi.height >= 0
    img = np.zeros((height, width))
    assert img[roi.slices()].shape == (roi.height, roi.width)


@FAST
@given(mask=hnp.arrays(bool, st.tuples(st.integers(1, 20), st.integers(1, 20))))
def test_mask_box_is_tight(mask):
    box = mask_box(mask)
    if not mask.any():
        assert box is None
        return
    inside = np.zeros_like(mask)
    inside[box.slices()] = True
    assert not (mask & ~inside).any()  # nothing outside
    sub = mask[box.slices()]
    assert sub[0].any() and sub[-1].any() and sub[:, 0].any() and sub[:, -1].any()  # tight


@FAST
@given(
    data=st.integers(1, 200).flatmap(
        lambda n: st.tuples(
            hnp.arrays(bool, n), hnp.arrays(np.uint8, n, elements=st.integers(0, 3))
        )
    )
)
def test_counts_and_scores(data):
    pred, labels = data
    c = M.counts(pred, labels)
    assert c.tp + c.fn == int(np.sum(labels == 1)) and c.fp <= int(np.sum(labels == 2))
    assert min(c) >= 0
    for v in (c.precision, c.recall, c.f1):
        assert 0.0 <= v <= 1.0
    if c.precision + c.recall > 0:
        assert np.isclose(c.f1, 2 * c.precision * c.recall / (c.precision + c.recall))
    # unlabelled pixels never count, whatever is predicted there
    flipped = np.where(labels == 0, ~pred, pred)
    assert M.counts(flipped, labels) == c
    half = len(pred) // 2
    assert M.counts(pred[:half], labels[:half]) + M.counts(pred[half:], labels[half:]) == c


@FAST
@given(
    rows=st.integers(1, 15).flatmap(
        lambda n: st.tuples(
            st.lists(st.floats(0, 1), min_size=n, max_size=n, unique=True),
            st.lists(
                st.tuples(st.integers(0, 50), st.integers(0, 50), st.integers(0, 50)),
                min_size=n,
                max_size=n,
            ),
        )
    )
)
def test_pr_curve_is_bounded(rows):
    grid, counts = rows
    tp, fp, fn = (np.array(v) for v in zip(*counts, strict=True))
    c = M.pr_curve(np.array(grid), tp, fp, fn)
    for a in (c.precision, c.recall, c.f1):
        assert np.all((a >= 0) & (a <= 1)) and np.all(np.isfinite(a))
    assert 0 <= c.best_f1 <= 1 and c.best_threshold in grid
    assert np.isclose(c.best_f1, c.f1.max())
    assert np.isfinite(c.average_precision) and c.average_precision >= -1e-12
    p, r, f = M.at_threshold(c, grid[0])
    assert 0 <= p <= 1 and 0 <= r <= 1 and 0 <= f <= 1


@FAST
@given(
    data=st.binary(max_size=64), prefix=st.sampled_from([b"", b"\x89PNG\r\n\x1a\n", b"\xff\xd8"])
)
def test_header_size_never_raises_on_arbitrary_bytes(data, prefix):
    size = D.encoded_size(prefix + data)
    assert size is None or (len(size) == 2 and min(size) >= 0)
    try:
        D.check_encoded(prefix + data, "x", max_pixels=1000)
    except D.FrameError as exc:
        assert "x:" in str(exc)


@FAST
@given(w=st.integers(1, 65535), h=st.integers(1, 65535))
def test_png_and_jpeg_headers_read_back(w, h):
    import struct

    assert D.encoded_size(png_claiming(w, h)) == (w, h)
    sof = (
        b"\xff\xd8\xff\xe0\x00\x04ab\xff\xc0\x00\x11\x08"
        + struct.pack(">HH", h, w)
        + b"\x03"
        + b"\0" * 9
    )
    assert D.encoded_size(sof) == (w, h)
