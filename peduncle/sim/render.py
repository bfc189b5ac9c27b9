"""Render a scene as the RGB-D camera sees it: ray casting (Open3D), shading, sensor models.

Colour: Lambert + Blinn-Phong with cast shadows (shadow rays towards the sun), leaf translucency,
sky ambient, auto exposure, white-balance error, vignetting, optical blur and sensor noise.
Depth: exact ray depth as a block matcher reports it (smoothed over its window, near objects
fattened, flying pixels where a window straddles a step), with stereo-like noise growing with the
square of range, spatially correlated, holes at depth edges (including the stereo occlusion band
beside near objects), on dark and on specular spots, random dropouts, and quantisation to
millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from . import appearance as A
from . import meshes as M
from . import params as P
from .params import ParamSet
from .scene import Scene

INVALID = np.uint32(0xFFFFFFFF)
STEREO_BASELINE_M = 0.05  # D435-like
# the block matcher: a window with disparities spread more than this (relative) holds a depth
# step; the nearer surface wins once it fills this fraction of the window
SURFACE_SPREAD = 0.03
FATTEN_FRACTION = 0.35


@dataclass
class RenderedFrame:
    colour: np.ndarray  # (H, W, 3) uint8 RGB
    depth_mm: np.ndarray  # (H, W) uint16, 0 = missing
    true_depth: np.ndarray  # (H, W) float32 metres along the optical axis, 0 = nothing hit
    parts: np.ndarray  # (H, W) uint8 part labels (meshes.PART_NAMES)
    instances: np.ndarray  # (H, W) uint16 instance ids, 0 = nothing
    depth_sigma: np.ndarray  # (H, W) float32 the noise model's sigma (m) per pixel


def pixel_rays(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """World-frame ray origins and directions, scaled so the hit distance is the z depth."""
    k = scene.camera.intrinsics
    u, v = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height, dtype=np.float64))
    d_cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
    d_world = d_cam @ scene.camera.rotation.T
    return np.broadcast_to(scene.camera.position, d_world.shape), d_world


def _barycentric(uv: np.ndarray) -> np.ndarray:
    return np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]]).astype(np.float32)


def _leaf_blades(mesh: dict, pid: np.ndarray) -> np.ndarray:
    """Which hit triangles are leaf blades (not the petioles, also labelled leaf)."""
    return (mesh["part"][pid] == M.LEAF) & (mesh["material"][pid] == M.LEAF_SURFACE)


def _surface_uv(mesh: dict, pid: np.ndarray, prim_uv: np.ndarray) -> np.ndarray:
    bary = _barycentric(prim_uv)
    return np.einsum("nk,nkc->nc", bary, mesh["uv"][mesh["triangles"][pid]])


def through_leaf_holes(
    rc,
    rays: np.ndarray,
    t: np.ndarray,
    prim: np.ndarray,
    prim_uv: np.ndarray,
    mesh: dict,
    seed: int,
    levels: ParamSet,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays that hit a hole of a leaf go on to what lies behind it (once)."""
    idx = np.flatnonzero(prim != INVALID)
    pid = prim[idx].astype(np.int64)
    blade = _leaf_blades(mesh, pid)
    sel, pid = idx[blade], pid[blade]
    if not sel.size:
        return t, prim, prim_uv
    holes = sel[
        A.leaf_holes(_surface_uv(mesh, pid, prim_uv[sel]), mesh["instance"][pid], seed, levels)
    ]
    if not holes.size:
        return t, prim, prim_uv
    eps = np.float32(1e-4)
    again = rays[holes].copy()
    again[:, :3] += (t[holes] + eps)[:, None] * again[:, 3:]
    hit = rc.cast_rays(o3d.core.Tensor(again))
    t, prim, prim_uv = t.copy(), prim.copy(), prim_uv.copy()
    p2 = hit["primitive_ids"].numpy()
    t[holes] = np.where(p2 != INVALID, t[holes] + eps + hit["t_hit"].numpy(), np.inf)
    prim[holes] = p2
    prim_uv[holes] = hit["primitive_uvs"].numpy()
    return t, prim, prim_uv


def render(
    scene: Scene,
    rng: np.random.Generator,
    appearance: A.Appearance | None = None,
    levels: ParamSet | None = None,
) -> RenderedFrame:
    """Ray-cast, shade and expose the scene; `appearance` switches on the real-camera effects of
    `sim.appearance` at `levels` (default: the `[appearance]` table). With none (the default)
    the close-up renderer runs unchanged."""
    look = appearance or A.Appearance()
    lv = levels if levels is not None or look.plain else P.appearance()
    k = scene.camera.intrinsics
    h, w = k.height, k.width
    mesh = scene.mesh
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(
        o3d.core.Tensor(mesh["vertices"]), o3d.core.Tensor(mesh["triangles"].astype(np.uint32))
    )

    origins, dirs = pixel_rays(scene)
    rays = np.concatenate([origins, dirs], axis=-1).astype(np.float32).reshape(-1, 6)
    hit = rc.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy()
    prim = hit["primitive_ids"].numpy()
    prim_uv = hit["primitive_uvs"].numpy()
    if look.leaf_texture:
        tex_seed = int(rng.integers(0, 2**31))
        t, prim, prim_uv = through_leaf_holes(rc, rays, t, prim, prim_uv, mesh, tex_seed, lv)
    valid = prim != INVALID
    idx = np.flatnonzero(valid)
    pid = prim[idx].astype(np.int64)
    uv = prim_uv[idx]
    bary = np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]]).astype(np.float32)
    tri = mesh["triangles"][pid]

    def interp(attr: np.ndarray) -> np.ndarray:
        return np.einsum("nk,nkc->nc", bary, attr[tri])

    view = dirs.reshape(-1, 3)[idx].astype(np.float32)
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    n = interp(mesh["vertex_normals"])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    n *= -np.sign(np.sum(n * view, axis=1, keepdims=True) + 1e-12)  # two-sided: face the camera
    albedo = interp(mesh["albedo"]) ** 2.2  # to linear
    mat = M.MATERIALS[mesh["material"][pid]]
    if look.leaf_texture:
        blade = np.flatnonzero(_leaf_blades(mesh, pid))
        tex = A.leaf_texture(
            _surface_uv(mesh, pid[blade], uv[blade]), mesh["instance"][pid[blade]], tex_seed, lv
        )
        albedo[blade] *= tex.albedo.astype(np.float32)
    points = rays[idx, :3] + t[idx, None] * rays[idx, 3:]

    light = scene.light
    sun = light.sun_dir.astype(np.float32)
    ndl = n @ sun
    # shadow rays leave from the side of the surface the sun is on
    side = np.where(ndl >= 0, 1.0, -1.0)[:, None]
    shadow_rays = np.concatenate(
        [points + side * n * 1.5e-3, np.broadcast_to(sun, points.shape)], axis=1
    )
    lit = ~rc.test_occlusions(o3d.core.Tensor(shadow_rays.astype(np.float32))).numpy()
    diffuse = (
        np.where(ndl > 0, ndl, -ndl * mat[:, 2]) * lit
    )  # translucent leaves glow when back-lit
    half = sun[None, :] - view
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    spec = mat[:, 0] * np.clip(np.sum(n * half, axis=1), 0, 1) ** mat[:, 1] * lit * (ndl > 0)
    if look.leaf_texture:
        spec[blade] *= tex.specular.astype(np.float32)
    # canopy darkening: the deeper inside the foliage, the less sky it sees
    sky_view = np.clip(0.55 + 0.45 * n[:, 2], 0.2, 1.0)
    lin = albedo * (
        light.ambient_rgb[None, :] * sky_view[:, None] + light.sun_rgb[None, :] * diffuse[:, None]
    )
    lin += spec[:, None] * light.sun_rgb[None, :]
    sky_gain = A.draw(rng, lv, "sky_gain") if look.backlight else 1.0
    if look.leaf_texture:  # a waxy leaf reflects the sky, most at grazing angles
        facing = np.clip(-np.sum(n[blade] * view[blade], axis=1), 0.0, 1.0)
        fresnel = 0.15 + 0.85 * (1.0 - facing) ** 3
        sky = (light.sky_rgb**2.2 * 1.6 * sky_gain).astype(np.float32)
        lin[blade] += (tex.sheen * fresnel * sky_view[blade]).astype(np.float32)[:, None] * sky

    image = np.empty((h * w, 3), np.float32)
    # sky / greenhouse roof where nothing is hit: brighter towards the top of the image
    rows = np.repeat(np.linspace(1.25, 0.85, h), w)
    image[:] = (light.sky_rgb[None, :] ** 2.2) * rows[:, None] * 1.6
    if look.backlight:  # the roof and the gaps in the canopy, much brighter than the crop
        image *= np.float32(sky_gain)
    image[idx] = lin
    image = image.reshape(h, w, 3)

    if look.backlight:  # auto exposure on the whole frame's median: the gaps clip
        lum_all = image[::4, ::4] @ np.array([0.2126, 0.7152, 0.0722], np.float32)
        target = A.draw(rng, lv, "exposure_median")
        gain = scene.exposure * target / max(float(np.median(lum_all)), 1e-4)
    else:
        # auto exposure on the centre of the frame, then white balance error and vignetting
        centre = image[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4]
        lum = float(np.mean(centre @ np.array([0.2126, 0.7152, 0.0722], np.float32)))
        gain = scene.exposure * 0.2 / max(lum, 1e-4)
    image *= np.clip(gain, 0.3, 8.0) * (1.0 + rng.normal(0, 0.035, 3)).astype(np.float32)
    if look.cast:
        image *= A.cast_gains(rng, lv)
    yy, xx = np.mgrid[0:h, 0:w]
    r2 = ((xx - k.cx) / w) ** 2 + ((yy - k.cy) / h) ** 2
    image *= (1.0 - 0.35 * r2)[..., None].astype(np.float32)
    if look.backlight:
        image = A.veiling_glare(image, light.sky_rgb**2.2, lv, rng)
    srgb = np.clip(image, 0, 1) ** (1 / 2.2)
    if look.blur:
        z = np.where(valid, t, 0).astype(np.float32).reshape(h, w)
        srgb = A.lens_blur(srgb, z, lv, rng)
    else:
        srgb = cv2.GaussianBlur(srgb, (0, 0), 0.6)
    if look.noise:
        noisy = A.camera_noise(srgb, lv, rng)
    else:
        noise = rng.normal(0, 1, srgb.shape).astype(np.float32) * (0.006 + 0.018 * np.sqrt(srgb))
        noisy = srgb + noise
    colour = np.clip(noisy * 255 + 0.5, 0, 255).astype(np.uint8)
    if look.jpeg:
        colour = A.jpeg_round_trip(colour, lv["jpeg_quality"])

    # ground-truth images
    parts = np.zeros(h * w, np.uint8)
    instances = np.zeros(h * w, np.uint16)
    parts[idx] = mesh["part"][pid]
    instances[idx] = mesh["instance"][pid]
    true_depth = np.zeros(h * w, np.float32)
    true_depth[idx] = t[idx]
    true_depth = true_depth.reshape(h, w)

    brightness = np.zeros(h * w, np.float32)
    brightness[idx] = srgb.reshape(-1, 3)[idx].mean(axis=1)
    specular = np.zeros(h * w, np.float32)
    specular[idx] = spec * gain
    depth_mm, sigma = depth_sensor(
        true_depth, brightness.reshape(h, w), specular.reshape(h, w), scene, rng
    )
    return RenderedFrame(
        colour, depth_mm, true_depth, parts.reshape(h, w), instances.reshape(h, w), sigma
    )


def depth_sensor(
    z: np.ndarray,
    brightness: np.ndarray,
    specular: np.ndarray,
    scene: Scene,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Stereo/structured-light depth from exact depth: noise, holes, quantisation (mm)."""
    k = scene.camera.intrinsics
    h, w = z.shape
    hit = z > 0
    true_z = z
    if k.depth_window_px > 1:  # positive wherever a surface was hit: `hit` stays
        z = block_match(z, k.fx * STEREO_BASELINE_M, k.depth_window_px, rng)
    sigma = (k.depth_noise_k * z**2).astype(np.float32)
    white = rng.standard_normal((h, w)).astype(np.float32)
    low = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 3.0) * 3.0
    noisy = z + sigma * (0.6 * white + 0.8 * low)

    missing = ~hit | (z < k.min_depth_m) | (z > k.max_depth_m)
    # depth edges: a jump to a neighbour larger than a few mm per 10 cm of range
    far = np.where(true_z > 0, true_z, 100.0)
    jump = np.zeros_like(z)
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        shifted = np.roll(far, (dy, dx), axis=(0, 1))
        jump = np.maximum(jump, np.abs(far - shifted))
    edge = hit & (jump > 0.01 + 0.03 * z)
    edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    missing |= edge & (rng.random((h, w)) < 0.75)
    # stereo occlusion: background just left of a nearer surface is not seen by the second imager
    occluded = np.zeros_like(hit)
    for s in range(2, 26, 2):
        nearer = np.roll(far, -s, axis=1)
        band = (
            k.fx
            * STEREO_BASELINE_M
            * (1.0 / np.maximum(nearer, 1e-3) - 1.0 / np.maximum(far, 1e-3))
        )
        occluded |= hit & (nearer < far - 0.02) & (s < band)
    missing |= occluded & (rng.random((h, w)) < 0.85)
    missing |= (brightness < 0.06) & (rng.random((h, w)) < 0.8)  # too dark to match
    missing |= (specular > 0.4) & (rng.random((h, w)) < 0.7)  # glare
    missing |= rng.random((h, w)) < 0.004
    depth_mm = np.where(missing, 0, np.clip(np.round(noisy * 1000.0), 0, 65535)).astype(np.uint16)
    return depth_mm, sigma


def block_match(z: np.ndarray, fb: float, window: int, rng: np.random.Generator) -> np.ndarray:
    """Depth as a window-based stereo matcher reports it (before noise and holes).

    A matcher finds one disparity per window, so: within one surface the window's disparities
    are averaged (a thin tube loses its round profile); where the window straddles a depth step
    the nearer surface wins once it fills `FATTEN_FRACTION` of the window (the farther one is
    partly occluded in the second image: foreground fattening); and where neither clearly wins,
    half the pixels get a sub-pixel blend of both (flying pixels). `fb` is fx times the baseline.
    """
    hit = z > 0
    d = np.where(hit, fb / np.maximum(z, 1e-6), 0).astype(np.float32)
    size = (window, window)
    # nothing beyond the image: zero padding throughout
    n_all = cv2.boxFilter(
        hit.astype(np.float32), -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT
    )
    s_all = cv2.boxFilter(d, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    out = s_all / np.maximum(n_all, 1)
    kernel = np.ones(size, np.uint8)
    dmax = cv2.dilate(d, kernel)
    dmin = np.minimum(cv2.erode(np.where(hit, d, np.float32(1e9)), kernel), dmax)
    # a window whose disparities spread more than a smooth surface's holds a depth step
    step = hit & ((dmax - dmin) > SURFACE_SPREAD * dmax)
    if step.any():
        r = window // 2
        pad = np.pad(d, r)
        h, w = d.shape
        # count and sum of each window's disparities on the near side of its midpoint (a
        # pixel without a step gets a midpoint no disparity reaches)
        mid = np.where(step, 0.5 * (dmax + dmin), np.float32(1e9)).astype(np.float32)
        n_near, s_near, ones = np.zeros_like(d), np.zeros_like(d), np.ones_like(d)
        for dy in range(window):
            for dx in range(window):
                v = pad[dy : dy + h, dx : dx + w]
                near = cv2.compare(v, mid, cv2.CMP_GE)
                cv2.accumulate(v, s_near, near)
                cv2.accumulate(ones, n_near, near)
        rows, cols = np.nonzero(step)
        n, sn = n_near[rows, cols], s_near[rows, cols]
        mean_near = sn / np.maximum(n, 1)
        mean_far = (s_all[rows, cols] - sn) / np.maximum(n_all[rows, cols] - n, 1)
        frac = n / np.maximum(n_all[rows, cols], 1)
        val = np.where(frac >= FATTEN_FRACTION, mean_near, mean_far)
        blend = (np.abs(frac - FATTEN_FRACTION) < 0.15) & (rng.random(len(rows)) < 0.5)
        out[rows, cols] = np.where(blend, frac * mean_near + (1 - frac) * mean_far, val)
    return np.where(hit & (out > 0), fb / np.maximum(out, 1e-6), 0).astype(np.float32)


def annotation_mask(
    parts: np.ndarray,
    instances: np.ndarray,
    target_peduncle: int,
    margin_px: int,
    positives: list[int] | None = None,
) -> np.ndarray:
    """The mask an annotator draws: 1 target peduncle, 2 surely not peduncle, 0 unlabelled.

    Unlabelled: every other peduncle (it may be a valid detection), and a thin ring around every
    peduncle, where a hand-drawn outline is uncertain. With `positives` (wide views: the
    peduncles of every visible fruit), those peduncle instances are 1 instead of the target's.
    """
    if positives is None:
        positive = instances == target_peduncle
    else:
        positive = np.isin(instances, np.asarray(positives, instances.dtype)) & (
            parts == M.PEDUNCLE
        )
    any_peduncle = parts == M.PEDUNCLE
    mask = np.full(parts.shape, 2, np.uint8)
    if margin_px > 0:
        size = 2 * margin_px + 1
        ring = cv2.dilate(
            any_peduncle.astype(np.uint8),
            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)),
        )
        mask[ring.astype(bool)] = 0
    mask[any_peduncle] = 0
    mask[positive] = 1
    return mask
