"""Triangle-mesh primitives for the synthetic greenhouse.

Every primitive returns vertices (N, 3) and triangles (M, 3) in a local or world frame; a
`SceneMesh` gathers them into one mesh with per-vertex albedo and per-triangle part, instance and
material, which is what the renderer ray-casts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import numpy as np

# Part labels of the ground-truth part image.
BACKGROUND, LEAF, STEM, FRUIT, PEDUNCLE, STRUCTURE = 0, 1, 2, 3, 4, 5
PART_NAMES = {
    BACKGROUND: "background",
    LEAF: "leaf",
    STEM: "stem",
    FRUIT: "fruit",
    PEDUNCLE: "peduncle",
    STRUCTURE: "structure",
}

# Materials: (specular strength, shininess, translucency).
MATTE, WAX, LEAF_SURFACE, BARK, METAL = 0, 1, 2, 3, 4
MATERIALS = np.array(
    [
        [0.02, 8.0, 0.0],
        [0.75, 90.0, 0.0],
        [0.22, 25.0, 0.35],
        [0.06, 12.0, 0.1],
        [0.45, 35.0, 0.0],
    ],
    dtype=np.float32,
)


def grid_triangles(n_rows: int, n_cols: int, wrap: bool = False) -> np.ndarray:
    """Two triangles per cell of an (n_rows x n_cols) vertex grid, optionally wrapping columns."""
    return _grid_triangles(n_rows, n_cols, wrap).copy()


@cache
def _grid_triangles(n_rows: int, n_cols: int, wrap: bool) -> np.ndarray:
    cols = n_cols if wrap else n_cols - 1
    r, c = np.meshgrid(np.arange(n_rows - 1), np.arange(cols), indexing="ij")
    r, c = r.ravel(), c.ravel()
    c1 = (c + 1) % n_cols
    a, b = r * n_cols + c, r * n_cols + c1
    d, e = (r + 1) * n_cols + c, (r + 1) * n_cols + c1
    return np.concatenate([np.stack([a, d, b], 1), np.stack([b, d, e], 1)]).astype(np.int32)


def _perpendicular(v: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0.0, 0.0]) if abs(v[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    p = np.cross(v, helper)
    return p / np.linalg.norm(p)


def tube(
    centreline: np.ndarray, radius: np.ndarray | float, sides: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """Tube along a polyline, frames by parallel transport (no twist), open ends."""
    c = np.asarray(centreline, dtype=np.float64)
    n = len(c)
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))
    tangents = np.gradient(c, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    normals = np.empty_like(c)
    normals[0] = _perpendicular(tangents[0])
    for i in range(1, n):
        m = normals[i - 1] - tangents[i] * np.dot(normals[i - 1], tangents[i])
        normals[i] = m / np.linalg.norm(m)
    binormals = np.cross(tangents, normals)
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = (
        np.cos(a)[None, :, None] * normals[:, None, :]
        + np.sin(a)[None, :, None] * binormals[:, None, :]
    )
    verts = c[:, None, :] + r[:, None, None] * ring
    return verts.reshape(-1, 3), grid_triangles(n, sides, wrap=True)


def bezier(points: np.ndarray, n: int) -> np.ndarray:
    """Cubic Bezier curve through 4 control points, sampled at n parameters."""
    p0, p1, p2, p3 = np.asarray(points, dtype=np.float64)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3


def arc_length(curve: np.ndarray) -> np.ndarray:
    """Cumulative arc length along a polyline, starting at 0."""
    seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


@dataclass(frozen=True)
class FruitShape:
    radius: float
    height: float
    lobes: int
    lobe_depth: float
    blockiness: float
    taper: float
    phase: float
    dimple: float  # depth of the hollow at the top where the peduncle emerges


def fruit(
    shape: FruitShape, n_theta: int = 40, n_phi: int = 26
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blocky, lobed sweet-pepper fruit centred on the origin, axis +z.

    A superellipsoid of revolution (exponent `blockiness`) modulated by `lobes` ridges that fade
    towards the top, narrowing towards the bottom, with a hollow at the top. Also returns each
    vertex's polar angle (0 at the top), which the caller uses to paint the calyx.
    """
    phi = np.linspace(0.0, np.pi, n_phi)
    theta = np.linspace(0.0, 2 * np.pi, n_theta, endpoint=False)
    ph, th = np.meshgrid(phi, theta, indexing="ij")
    verts = fruit_surface(shape, ph, th).reshape(-1, 3)
    return verts, grid_triangles(n_phi, n_theta, wrap=True), ph.ravel()


def fruit_surface(shape: FruitShape, ph: np.ndarray, th: np.ndarray) -> np.ndarray:
    """Points (..., 3) of the fruit's surface at polar angles `ph` (0 at the top) and azimuths
    `th`, local frame (what `fruit` samples on its grid)."""
    s, c = np.sin(ph), np.cos(ph)
    e = 2.0 / shape.blockiness
    lobe = 1.0 + shape.lobe_depth * np.cos(shape.lobes * th + shape.phase) * (
        0.35 + 0.65 * (1 - c) / 2
    )
    taper = 1.0 - shape.taper * (1 - c) / 2
    rho = shape.radius * np.abs(s) ** e * lobe * taper
    z = 0.5 * shape.height * np.sign(c) * np.abs(c) ** e
    z -= shape.dimple * np.exp(-((ph / 0.42) ** 2))
    return np.stack([rho * np.cos(th), rho * np.sin(th), z], axis=-1)


def sepal(
    shape: FruitShape,
    azimuth: float,
    base: float,
    reach: float,
    half_width: float,
    lift: float,
    curl: float,
    n_u: int = 6,
    n_v: int = 3,
) -> np.ndarray:
    """One sepal of the calyx lying over the fruit's shoulder, local frame: a pointed blade
    from `base` to `reach` (distances from the fruit's axis) along `azimuth`, `half_width`
    wide at its base and tapering to its tip, standing `lift` off the fruit's surface (the
    calyx's fleshy thickness) and its tip curling `curl` further away from it. Returns the
    (n_u * n_v, 3) vertices of an (n_u x n_v) grid (`grid_triangles`)."""
    # the polar angle at each distance from the axis along this azimuth (rho grows with it
    # over the upper half of the fruit)
    grid = np.linspace(0.0, np.pi / 2, 64)
    rho = np.maximum.accumulate(np.linalg.norm(fruit_surface(shape, grid, azimuth)[:, :2], axis=1))
    u = np.linspace(0.0, 1.0, n_u)
    v = np.linspace(-1.0, 1.0, n_v)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    dist = base + (reach - base) * uu
    ph = np.interp(dist, rho, grid)
    th = azimuth + vv * half_width * (1.0 - uu) ** 0.8 / np.maximum(dist, 1e-4)
    p = fruit_surface(shape, ph, th)
    # outward surface normal by finite differences (polar angle down the fruit, azimuth round)
    dp_ph = fruit_surface(shape, ph + 1e-4, th) - p
    dp_th = fruit_surface(shape, ph, th + 1e-4) - p
    n = np.cross(dp_ph, dp_th)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    return (p + n * (lift + curl * uu**2)[..., None]).reshape(-1, 3)


def fruit_top(shape: FruitShape) -> np.ndarray:
    """Where the peduncle leaves the fruit (bottom of the top hollow), local frame."""
    return np.array([0.0, 0.0, 0.5 * shape.height - shape.dimple])


def leaf(
    length: float, width: float, droop: float, cup: float, n_u: int = 10, n_v: int = 5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ovate leaf blade in its local frame: petiole at the origin, midrib along +x, face +z.

    `droop` bends the blade down along its length, `cup` folds it along the midrib. Also returns
    each vertex's signed distance across the blade (-1..1), used for the midrib's lighter colour.
    """
    u = np.linspace(0.0, 1.0, n_u)
    v = np.linspace(-1.0, 1.0, n_v)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    half_w = 0.5 * width * np.sin(np.pi * np.clip(uu, 0, 1) ** 0.75) ** 0.9
    x = length * uu
    y = vv * half_w
    z = -droop * (uu**2) * length + cup * np.abs(y)
    verts = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    return verts, grid_triangles(n_u, n_v), vv.ravel()


def quad(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(corners, dtype=np.float64), np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)


def rotation_from_z(axis: np.ndarray, spin: float = 0.0) -> np.ndarray:
    """Rotation taking +z to `axis`, with a spin about it."""
    z = np.asarray(axis, dtype=np.float64)
    z = z / np.linalg.norm(z)
    x = _perpendicular(z)
    y = np.cross(z, x)
    base = np.stack([x, y, z], axis=1)
    cs, sn = np.cos(spin), np.sin(spin)
    spin_m = np.array([[cs, -sn, 0.0], [sn, cs, 0.0], [0.0, 0.0, 1.0]])
    return base @ spin_m


@dataclass
class SceneMesh:
    """One mesh for the whole scene, with the attributes the renderer looks up per hit."""

    vertices: list[np.ndarray] = field(default_factory=list)
    triangles: list[np.ndarray] = field(default_factory=list)
    albedo: list[np.ndarray] = field(default_factory=list)
    part: list[np.ndarray] = field(default_factory=list)
    instance: list[np.ndarray] = field(default_factory=list)
    material: list[np.ndarray] = field(default_factory=list)
    # per-vertex surface coordinates in metres (a leaf's along / across its midrib, before it
    # is bent; zero elsewhere): the leaf texture of `sim.appearance` is drawn in them
    uv: list[np.ndarray] = field(default_factory=list)
    _n_vertices: int = 0
    _next_instance: int = 1

    def new_instance(self) -> int:
        i = self._next_instance
        self._next_instance += 1
        return i

    def add(
        self,
        verts: np.ndarray,
        tris: np.ndarray,
        albedo: np.ndarray,
        part: int,
        instance: int,
        material: int | np.ndarray,
        uv: np.ndarray | None = None,
    ) -> None:
        verts = np.asarray(verts, dtype=np.float32)
        albedo = np.broadcast_to(np.asarray(albedo, dtype=np.float32), verts.shape)
        self.vertices.append(verts)
        self.triangles.append(np.asarray(tris, dtype=np.int32) + self._n_vertices)
        self.albedo.append(albedo)
        m = len(tris)
        self.part.append(np.full(m, part, np.uint8))
        self.instance.append(np.full(m, instance, np.uint16))
        self.material.append(np.broadcast_to(np.asarray(material, np.uint8), (m,)))
        self.uv.append(
            np.zeros((len(verts), 2), np.float32) if uv is None else np.asarray(uv, np.float32)
        )
        self._n_vertices += len(verts)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {
            "vertices": np.concatenate(self.vertices),
            "triangles": np.concatenate(self.triangles),
            "albedo": np.concatenate(self.albedo),
            "part": np.concatenate(self.part),
            "instance": np.concatenate(self.instance),
            "material": np.concatenate(self.material),
            "uv": np.concatenate(self.uv),
        }
        out["vertex_normals"] = vertex_normals(out["vertices"], out["triangles"])
        return out


def vertex_normals(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (smooth shading)."""
    v = verts.astype(np.float64)
    fn = np.cross(v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]])
    n = np.zeros_like(v)
    for c in range(3):
        for k in range(3):
            n[:, c] += np.bincount(tris[:, k], weights=fn[:, c], minlength=len(v))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.maximum(norm, 1e-12)).astype(np.float32)
