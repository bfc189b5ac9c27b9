"""Appearance effects of a real greenhouse camera, opt-in (on by default for wide views only).

Each effect is one switch of `Appearance`; their levels are the `[appearance]` table of
`peduncle/data/greenhouse.toml` (measured on real frames: docs/simulator.md, "Wide views").

- ``leaf-texture``: leaves speckled with pale dots, yellow mottling, lighter lateral veins, a fine
  grain, patchy specular highlights and a waxy sheen reflecting the sky, and small holes the
  rays pass through. Drawn procedurally in each leaf's own surface coordinates (metres along and
  across its midrib), so a texture keeps its size on the leaf whatever the range.
- ``backlight``: the roof and the gaps in the canopy much brighter than the foliage (they clip),
  auto exposure on the whole frame's median (the gaps do not darken the crop), veiling glare
  around the clipped areas and a haze that lifts the blacks.
- ``blur``: focus blur (a fixed-focus lens: a base blur plus defocus growing away from the focus
  distance) and motion blur (the robot moving along the row) instead of the close-up's slight
  optical blur.
- ``noise``: a processed camera's noise in flat areas (read and shot noise, partly correlated
  between neighbours by demosaicing) instead of the close-up's raw-sensor level.
- ``cast``: colour casts: the camera's white balance off towards warm, per frame.
- ``jpeg``: the colour frame goes through JPEG once inside the camera chain (at
  `jpeg_quality`), whatever `--colour` stores it as. Off in the ``real`` set: the real frames
  measured show no JPEG blocking.

With every switch off (`Appearance()`, the close-up default) the renderer runs exactly the
close-up path: no random draw and no pixel changes.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import cv2
import numpy as np

from .params import ParamSet

EFFECTS = ("leaf-texture", "backlight", "blur", "noise", "cast", "jpeg")
# the effects a real frame shows: the default of wide views
REAL = ("leaf-texture", "backlight", "blur", "noise", "cast")
VIEWS = ("closeup", "wide")


@dataclass(frozen=True)
class Appearance:
    leaf_texture: bool = False
    backlight: bool = False
    blur: bool = False
    noise: bool = False
    cast: bool = False
    jpeg: bool = False

    @property
    def plain(self) -> bool:
        return not any(getattr(self, f.name) for f in fields(self))

    @property
    def effects(self) -> tuple[str, ...]:
        return tuple(e for e in EFFECTS if getattr(self, e.replace("-", "_")))

    def describe(self) -> str:
        return ",".join(self.effects) or "none"

    @classmethod
    def of(cls, effects) -> Appearance:
        unknown = set(effects) - set(EFFECTS)
        if unknown:
            raise ValueError(
                f"unknown appearance effect(s) {', '.join(sorted(unknown))} "
                f"(known: {', '.join(EFFECTS)})"
            )
        return cls(**{e.replace("-", "_"): e in effects for e in EFFECTS})


def parse_appearance(text: str | None, view: str = "closeup") -> Appearance:
    """`auto` (or None): the real set for wide views, none for close-ups; `none`, `real`, `all`,
    or a comma list of `EFFECTS`."""
    if view not in VIEWS:
        raise ValueError(f"view must be one of {', '.join(VIEWS)}, got {view!r}")
    text = (text or "auto").strip().lower()
    if text == "auto":
        return Appearance.of(REAL if view == "wide" else ())
    if text == "none":
        return Appearance()
    if text == "real":
        return Appearance.of(REAL)
    if text == "all":
        return Appearance.of(EFFECTS)
    return Appearance.of([t.strip() for t in text.split(",") if t.strip()])


# ------------------------------------------------------------------------------ procedural noise

# a fixed random lattice (the same on every run): the texture's noise looks values up in it,
# shifted per leaf; it repeats every 256 cells, far more than a leaf spans
_LATTICE = np.random.default_rng(20261217).random((256, 256))


def _hash(*keys: np.ndarray) -> np.ndarray:
    """A uniform value in [0, 1) per element from integer keys (FNV-1a, then a finaliser)."""
    h = np.full(np.broadcast(*keys).shape, 2166136261, np.uint32)
    for k in keys:
        h = (h ^ (np.asarray(k, np.int64) & 0xFFFFFFFF).astype(np.uint32)) * np.uint32(16777619)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    return h.astype(np.float64) / 4294967296.0


_FLAT = _LATTICE.ravel()


def _offsets(key: np.ndarray, salt: int) -> tuple[np.ndarray, np.ndarray]:
    k = (np.asarray(key, np.int64) * 2654435761 + salt * 40503) & 0xFFFF
    return (k & 255).astype(np.int32), (k >> 8).astype(np.int32)


def _cells(ix: np.ndarray, iy: np.ndarray, key: np.ndarray, salt: int) -> np.ndarray:
    """A uniform value per lattice cell, a different field per (key, salt)."""
    ox, oy = _offsets(key, salt)
    return _FLAT[(((ix + ox) & 255) << 8) | ((iy + oy) & 255)]


def value_noise(
    x: np.ndarray, y: np.ndarray, cell: float, key: np.ndarray, salt: int = 0
) -> np.ndarray:
    """Smooth noise in [0, 1) of lattice spacing `cell` (same units as x, y), one field per key."""
    gx, gy = x / cell, y / cell
    ix, iy = np.floor(gx), np.floor(gy)
    fx, fy = gx - ix, gy - iy
    ox, oy = _offsets(key, salt)
    ix, iy = ix.astype(np.int32) + ox, iy.astype(np.int32) + oy
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    x0, x1, y0, y1 = (ix & 255) << 8, ((ix + 1) & 255) << 8, iy & 255, (iy + 1) & 255
    a, b, c, d = _FLAT[x0 | y0], _FLAT[x1 | y0], _FLAT[x0 | y1], _FLAT[x1 | y1]
    return (a + (b - a) * sx) * (1 - sy) + (c + (d - c) * sx) * sy


def dots(
    x: np.ndarray, y: np.ndarray, cell: float, density: np.ndarray, radius: float, key, salt: int
) -> np.ndarray:
    """Round dots, at most one per lattice cell (with probability `density`), of radius up to
    `radius` cells: a mask."""
    gx, gy = x / cell, y / cell
    ix, iy = np.floor(gx).astype(np.int32), np.floor(gy).astype(np.int32)
    present = _cells(ix, iy, key, salt) < density
    size = radius * (0.4 + 0.6 * _cells(ix, iy, key, salt + 3))
    cx = size + (1 - 2 * size) * _cells(ix, iy, key, salt + 1)
    cy = size + (1 - 2 * size) * _cells(ix, iy, key, salt + 2)
    return present & (np.hypot(gx - ix - cx, gy - iy - cy) < size)


# ---------------------------------------------------------------------------------- leaf texture


@dataclass
class LeafTexture:
    albedo: np.ndarray  # (n, 3) multiplier of the (linear) albedo
    specular: np.ndarray  # (n,) multiplier of the specular highlight
    sheen: np.ndarray  # (n,) strength of the sky's reflection


class _Leaves:
    """Per-leaf draws (from the leaf's id and the frame's seed) for the hits of many leaves."""

    def __init__(self, leaf: np.ndarray, seed: int, lv: ParamSet):
        ids, self.inverse = np.unique(np.asarray(leaf, np.int64), return_inverse=True)
        self.ids = (ids * 7919 + seed) & 0xFFFFFFFF
        self.key = self.ids[self.inverse]
        self.lv = lv

    def uniform(self, salt: int, name: str | None = None) -> np.ndarray:
        v = _hash(self.ids, np.full(len(self.ids), salt))
        if name is not None:
            lo, hi = self.lv[name]
            v = lo + (hi - lo) * v
        return v[self.inverse]


def leaf_holes(uv: np.ndarray, leaf: np.ndarray, seed: int, lv: ParamSet) -> np.ndarray:
    """Which leaf hits fall in a small hole (the ray goes on through it)."""
    u, v = uv[:, 0].astype(np.float32), uv[:, 1].astype(np.float32)
    leaves = _Leaves(leaf, seed, lv)
    holed = leaves.uniform(16) < lv["hole_probability"]
    density = leaves.uniform(17, "hole_density")
    return holed & dots(u, v, lv["hole_cell_m"], density, 0.4, leaves.key, 30)


def leaf_texture(uv: np.ndarray, leaf: np.ndarray, seed: int, lv: ParamSet) -> LeafTexture:
    """The texture at leaf hits: `uv` (n, 2) metres along / across the midrib, `leaf` (n,)
    instance ids, `seed` the frame's texture seed (so a leaf's pattern differs between frames)."""
    u, v = uv[:, 0].astype(np.float32), uv[:, 1].astype(np.float32)
    leaves = _Leaves(leaf, seed, lv)
    key = leaves.key
    # fine grain of the leaf surface
    grain = value_noise(u, v, lv["grain_cell_m"], key, 1) - 0.5
    mul = np.repeat((1.0 + lv["grain_amount"] * grain)[:, None], 3, axis=1)
    # lateral veins leave the midrib at about 50 degrees towards the tip, a little lighter
    spacing = leaves.uniform(11, "vein_spacing_m")
    phase = (u - 0.85 * np.abs(v)) / spacing
    vein = np.abs(phase - np.round(phase)) * spacing < 0.5 * lv["vein_width_m"]
    mul[vein] *= lv["vein_gain"]
    # yellow mottling on some leaves (virus, nutrient or spray marks)
    mottled = leaves.uniform(12) < lv["mottle_probability"]
    patch = value_noise(u, v, lv["mottle_cell_m"], key, 2)
    patch = np.clip((patch - 0.55) / 0.15, 0.0, 1.0) * mottled * leaves.uniform(13, "mottle_amount")
    mul *= 1.0 + patch[:, None] * np.asarray(lv["mottle_tint"])[None, :]
    # pale speckles (dust, residue, thrips damage)
    speck = dots(u, v, lv["speckle_cell_m"], leaves.uniform(14, "speckle_density"), 0.45, key, 20)
    mul[speck] *= np.asarray(lv["speckle_tint"])[None, :]
    # patchy highlights (an uneven waxy cuticle) and the sky it reflects
    spec = 0.35 + 1.3 * value_noise(u, v, lv["gloss_cell_m"], key, 3)
    sheen = leaves.uniform(15, "sheen") * (0.6 + 0.8 * value_noise(u, v, 0.02, key, 4))
    return LeafTexture(mul, spec, sheen)


# -------------------------------------------------------------------------------- camera effects


def draw(rng: np.random.Generator, lv: ParamSet, key: str) -> float:
    return lv.uniform(rng, key)


def veiling_glare(
    image: np.ndarray, sky_rgb: np.ndarray, lv: ParamSet, rng: np.random.Generator
) -> np.ndarray:
    """Light scattered in the lens from the clipped areas: a wide halo around them, and a haze
    of the sky's colour over the whole frame (it lifts the blacks). `image` linear and exposed
    (1 = clipping)."""
    h, w = image.shape[:2]
    lum = image @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    excess = np.clip(image, 0.0, 4.0) * (lum > 0.9)[..., None]
    small = cv2.resize(excess, (w // 8, h // 8), interpolation=cv2.INTER_AREA)
    halo = cv2.GaussianBlur(small, (0, 0), max(h, w) / 8 / 40.0)
    halo = cv2.resize(halo, (w, h), interpolation=cv2.INTER_LINEAR)
    glare = draw(rng, lv, "glare")
    haze = (
        draw(rng, lv, "haze") * np.asarray(sky_rgb, np.float32) / max(float(np.mean(sky_rgb)), 1e-6)
    )
    return image + glare * halo + haze[None, None, :].astype(np.float32)


def line_kernel(length: float, angle_deg: float) -> np.ndarray:
    """A normalised motion-blur kernel: a line of `length` pixels at `angle_deg`."""
    size = int(np.ceil(length)) | 1
    k = np.zeros((size, size), np.float32)
    c = size // 2
    a = np.radians(angle_deg)
    for t in np.linspace(-length / 2, length / 2, max(2 * size, 2)):
        x, y = c + t * np.cos(a), c + t * np.sin(a)
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        corners = ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)))
        corners += ((0, 1, (1 - fx) * fy), (1, 1, fx * fy))
        for dx, dy, wt in corners:  # bilinear splat of the line's sample
            if 0 <= x0 + dx < size and 0 <= y0 + dy < size:
                k[y0 + dy, x0 + dx] += wt
    return k / k.sum()


def lens_blur(
    srgb: np.ndarray, depth: np.ndarray, lv: ParamSet, rng: np.random.Generator
) -> np.ndarray:
    """Focus blur (base + defocus by depth, blended between a few blur levels) and motion blur."""
    base = draw(rng, lv, "focus_sigma_px")
    focus = draw(rng, lv, "focus_distance_m")
    per = lv["defocus_px_m"]
    z = np.where(depth > 0, depth, 10.0)
    sigma = np.sqrt(base**2 + (per * np.abs(1.0 / z - 1.0 / focus)) ** 2)
    levels = np.array([base, base + 0.7, base + 1.6, base + 3.0])
    stack = np.stack([cv2.GaussianBlur(srgb, (0, 0), s) for s in levels])
    pos = np.interp(sigma, levels, np.arange(len(levels))).astype(np.float32)
    i = np.minimum(pos.astype(np.int64), len(levels) - 2)
    f = (pos - i)[..., None]
    rows, cols = np.indices(i.shape)
    out = stack[i, rows, cols] * (1 - f) + stack[i + 1, rows, cols] * f
    length = draw(rng, lv, "motion_blur_px")
    if length >= 1.0:
        out = cv2.filter2D(out, -1, line_kernel(length, draw(rng, lv, "motion_angle_deg")))
    return out


def camera_noise(srgb: np.ndarray, lv: ParamSet, rng: np.random.Generator) -> np.ndarray:
    """A processed colour camera's noise (0..1 units): read + shot noise, a part correlated
    over neighbours (demosaicing, denoising)."""
    h, w, _ = srgb.shape
    sigma = lv["noise_read"] + lv["noise_shot"] * np.sqrt(np.clip(srgb, 0, 1))
    white = rng.standard_normal((h, w, 3)).astype(np.float32)
    low = cv2.GaussianBlur(rng.standard_normal((h, w, 3)).astype(np.float32), (0, 0), 1.0) * 2.0
    return srgb + sigma * (0.7 * white + 0.7 * low)


def cast_gains(rng: np.random.Generator, lv: ParamSet) -> np.ndarray:
    """Per-channel gains of a white balance off towards warm (linear RGB)."""
    lo, hi = lv["cast_gains"]
    return rng.uniform(lo, hi).astype(np.float32)


def jpeg_round_trip(colour: np.ndarray, quality: int) -> np.ndarray:
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(colour, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    )
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
