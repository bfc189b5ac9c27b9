"""Sample one wide greenhouse view: a stretch of the row seen from the aisle (opt-in).

Where a close-up (`sim.scene`) shows one large centred target fruit as the eye-in-hand camera
sees it just before picking, a wide view is what a fixed RealSense-class camera sees 0.4-1.0 m
from the crop: 1280x720, several plants (stems), many small fruit anywhere in the frame, each
with its peduncle to the stem, dense foliage in front of and behind the stems, and the rows
behind. Layout and camera are the `[wide]` table of `peduncle/data/greenhouse.toml`.

World frame as in close-ups (metres, +z up, the row along +x, the aisle at -y), but the origin
is the row (the stems' mean plane, y = 0) straight ahead of the camera, at the height of the
middle of the fruit band.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..config import CameraConfig
from . import meshes as M
from . import params as P
from .params import ParamSet
from .scene import (
    UP,
    Camera,
    FruitTruth,
    Light,
    Scene,
    SceneBuilder,
    _unit,
    cut_of,
    drift_light,
    sample_light,
)
from .structure import PLAIN, Structure

# HSV ranges of plant tissue: moved together by `[wide] plant_hsv_shift`, so the peduncle's green
# keeps overlapping the leaves' and the stems'
PLANT_GREENS = ("stem_hsv", "leaf_hsv", "peduncle_hsv", "calyx_hsv")


class WideBuilder(SceneBuilder):
    """A scene builder with coarser meshes: a fruit or a branch spans fewer pixels here."""

    fruit_grid = (28, 18)
    branch_grid = (8, 6)
    sepal_grid = (4, 3)
    calyx_cup_grid = (4, 8)


def wide_camera(camera: CameraConfig, wide: ParamSet | None = None) -> CameraConfig:
    """The wide view's colour camera ([wide.camera]: size, intrinsics, depth window and near
    limit); depth range and noise otherwise as `camera`."""
    c = dict((wide or P.wide())["camera"])
    return CameraConfig(
        width=int(c["width"]),
        height=int(c["height"]),
        fx=float(c["fx"]),
        fy=float(c["fy"]),
        cx=float(c["cx"]),
        cy=float(c["cy"]),
        min_depth_m=float(c.get("min_depth_m", camera.min_depth_m)),
        max_depth_m=camera.max_depth_m,
        depth_noise_k=camera.depth_noise_k,
        depth_window_px=int(c.get("depth_window_px", camera.depth_window_px)),
    )


@dataclass(frozen=True)
class Pass:
    """A recording's pass along the row: the camera's distance from the row and its height."""

    distance: float
    height: float


def sample_pass(rng: np.random.Generator, wide: ParamSet) -> Pass:
    return Pass(wide.uniform(rng, "camera_distance"), wide.uniform(rng, "camera_height"))


def _stem_line(rng: np.random.Generator, x: float, y: float, lean: float, z0: float, z1: float):
    zs = np.linspace(z0, z1, 20)
    wob = 0.005 * np.sin(zs[:, None] * rng.uniform(4, 10, 2) + rng.uniform(0, 6, 2))
    return np.column_stack([x + lean * (zs - z0) + wob[:, 0], y + wob[:, 1], zs])


def _at(line: np.ndarray, z: float) -> np.ndarray:
    return np.array([np.interp(z, line[:, 2], line[:, 0]), np.interp(z, line[:, 2], line[:, 1]), z])


def sample_wide_scene(
    rng: np.random.Generator,
    cultivar: ParamSet,
    site: ParamSet,
    plant: ParamSet,
    camera_cfg: CameraConfig,
    light_base: Light | None = None,
    row_pass: Pass | None = None,
    wide: ParamSet | None = None,
    structure: Structure = PLAIN,
) -> Scene:
    """One wide view: the camera, the front row's stems with fruit, peduncles, nodes and leaves,
    foliage filling the view behind, the rows behind with their fruit, the greenhouse.
    `structure` as in `sample_scene` (the fork on the front row's nodes, the calyx on every
    fruit with a peduncle)."""
    wd = wide or P.wide()
    shift = tuple(wd["plant_hsv_shift"])
    cv = P.shifted(cultivar, PLANT_GREENS, shift)
    pl = P.shifted(plant, PLANT_GREENS, shift)
    b = WideBuilder(rng, cv, site, pl)
    row_pass = row_pass or sample_pass(rng, wd)
    k = camera_cfg

    # -- camera: on the aisle side, `distance` from the row, roughly square to it
    dist = float(
        np.clip(
            row_pass.distance + rng.normal(0, wd["camera_distance_jitter"]),
            *wd["camera_distance"],
        )
    )
    cam_pos = np.array([0.0, -dist, row_pass.height + rng.normal(0, 0.02)])
    yaw, pitch, roll = (
        np.radians(wd.uniform(rng, f"camera_{a}")) for a in ("yaw", "pitch", "roll")
    )
    fwd = np.array([np.sin(yaw) * np.cos(pitch), np.cos(yaw) * np.cos(pitch), np.sin(pitch)])
    right = _unit(np.cross(fwd, UP))
    down = np.cross(fwd, right)
    right, down = (
        np.cos(roll) * right + np.sin(roll) * down,
        -np.sin(roll) * right + np.cos(roll) * down,
    )
    camera = Camera(np.stack([right, down, fwd], axis=1), cam_pos, k)

    # the part of the row plane in view (plus a margin for what reaches in from outside)
    def on_row(px: float, py: float) -> np.ndarray:
        ray = camera.rotation @ np.array([(px - k.cx) / k.fx, (py - k.cy) / k.fy, 1.0])
        return cam_pos + ray * (-cam_pos[1] / ray[1])

    corners = np.array([on_row(x, y) for x in (0, k.width) for y in (0, k.height)])
    x0, x1 = corners[:, 0].min(), corners[:, 0].max()
    z0, z1 = corners[:, 2].min(), corners[:, 2].max()
    margin = wd["view_margin"]

    # -- the front row: stems along x (a double row: stems at two depths), leaning both ways
    structure_inst = b.mesh.new_instance()  # strings, posts, pipes, floor
    stems = []
    x = x0 - margin - rng.uniform(0, wd["stem_spacing"][1])
    while x < x1 + margin:
        y = wd.uniform(rng, "stem_depth")
        lean = wd.uniform(rng, "stem_lean")
        line = _stem_line(rng, x, y, lean, z0 - 0.6, z1 + 0.6)
        r = pl.uniform(rng, "stem_radius")
        b.add_tube(line, r, pl, "stem_hsv", M.STEM, b.mesh.new_instance(), M.BARK, sides=10)
        stems.append((line, r))
        if rng.random() < pl["wire_probability"]:  # the string the stem is trained on
            top = line[-1] + np.array([0.01, 0.0, 0.0])
            verts, tris = M.tube(np.stack([line[0] + [0.012, 0, 0], top]), 0.0012, 6)
            b.mesh.add(
                verts, tris, np.array([0.85, 0.85, 0.8]), M.STRUCTURE, structure_inst, M.MATTE
            )
        x += wd.uniform(rng, "stem_spacing")

    fruits: list[FruitTruth] = []

    def add_fruit_on(line: np.ndarray, stem_r: float, z: float, row: int, clutter: bool) -> None:
        """A fruit hanging beside the stem at height z, its peduncle to a node on the stem."""
        fruit_axis = _unit(UP + rng.normal(0, 0.22, 3) * np.array([1, 1, 0]))
        az = np.radians(-90 + rng.uniform(-75, 75)) if row == 0 else rng.uniform(0, 2 * np.pi)
        gap = rng.uniform(0.0, 0.05)
        r_guess = float(np.mean(cv["fruit_radius"]))
        c = _at(line, z) + (r_guess + stem_r + gap) * np.array([np.cos(az), np.sin(az), 0.0])
        inst, shape, top, rot, colour = b.add_fruit(c, fruit_axis)
        flat = bool(rng.random() < cv["peduncle_flat_probability"])
        curve, ped_r = b.peduncle_curve(top, fruit_axis, shape, _at(line, z) - c, flat)
        ped = b.add_peduncle(curve, ped_r)
        if structure.calyx:
            b.add_calyx(inst, shape, top, rot, curve, ped_r)
        end = curve[-1]
        node = _at(line, end[2] + rng.uniform(-0.01, 0.03))
        if rng.random() < 0.35:
            b.add_branch(node, end, max(pl.uniform(rng, "branch_radius"), ped_r * 1.1))
        else:
            tip = b.add_branch(node, end, pl.uniform(rng, "branch_radius"), rng.uniform(0.02, 0.08))
            if clutter:
                b.add_leaf(tip, _unit(tip - node) + np.array([0, 0, rng.uniform(-0.5, 0.3)]))
        if clutter:
            if structure.fork:
                b.add_fork(end, ped_r, top)
            for _ in range(wd.integer(rng, "node_petioles")):
                a = rng.uniform(0, 2 * np.pi)
                b.add_petiole_leaf(end, np.array([np.cos(a), np.sin(a), rng.uniform(-0.9, 0.5)]))
        cut, axis = cut_of(curve)
        fruits.append(FruitTruth(inst, ped, c, top, curve, ped_r, cut, axis, colour, flat, row))

    # fruit on the front row's stems: a density over the row plane in view, kept apart
    area = (x1 - x0 + 2 * 0.05) * (z1 - z0 + 2 * 0.05)
    n_fruit = int(np.clip(round(wd.uniform(rng, "fruit_density") * area), *wd["fruits"]))
    placed: list[np.ndarray] = []
    for _ in range(n_fruit):
        for _try in range(12):
            p = np.array([rng.uniform(x0 - 0.05, x1 + 0.05), rng.uniform(z0 - 0.05, z1 + 0.05)])
            if all(np.linalg.norm(p - q) > wd["fruit_spacing"] for q in placed):
                break
        else:
            continue
        placed.append(p)
        line, r = min(stems, key=lambda s: abs(_at(s[0], p[1])[0] - p[0]))
        add_fruit_on(line, r, p[1], 0, clutter=True)

    # leaves of the front row: on the stems and on side branches, many reaching into the aisle
    for line, _r in stems:
        n = int(round(wd.uniform(rng, "leaves_per_metre") * (z1 - z0 + 2 * margin)))
        for _ in range(n):
            z = rng.uniform(z0 - margin, z1 + margin)
            a = rng.uniform(0, 2 * np.pi)
            out = np.array([np.cos(a), np.sin(a) - wd["aisle_bias"], rng.uniform(-0.6, 0.5)])
            origin = _at(line, z)
            if rng.random() < 0.55:
                origin = b.add_branch(
                    origin,
                    origin + _unit(out) * rng.uniform(0.04, 0.2),
                    pl.uniform(rng, "branch_radius") * 0.8,
                )
            b.add_leaf(origin, out + rng.normal(0, 0.35, 3) + np.array([0, 0, -0.2]))

    # -- behind the front row: foliage along camera rays, and the rows behind with fruit
    row = site.uniform(rng, "row_spacing")
    # as many as keep the gaps about as small at every range (a farther camera sees more of the
    # rows behind, each leaf smaller): `background_leaves` at 0.7 m, scaled by the view's area
    scale = ((dist + 1.0) / 1.7) ** 2
    for _ in range(int(round(wd.integer(rng, "background_leaves") * scale))):
        px = np.array([rng.uniform(-0.1, 1.1) * k.width, rng.uniform(-0.1, 1.1) * k.height])
        ray = camera.rotation @ np.array([(px[0] - k.cx) / k.fx, (px[1] - k.cy) / k.fy, 1.0])
        y = rng.choice(
            [rng.uniform(0.1, 0.35), rng.uniform(0.35, row), rng.uniform(row, 3 * row)],
            p=[0.4, 0.3, 0.3],
        )
        b.add_leaf(  # at `y` behind the row plane; far ones larger (they only fill the view)
            cam_pos + ray * (y + dist) / max(ray[1], 0.3),
            rng.normal(0, 1, 3) + np.array([0, 0, -0.2]),
            length=pl.uniform(rng, "leaf_length") * rng.uniform(0.8, 1.4) * (1 + 0.8 * y / row),
        )
    for r_i, y_row in ((1, row), (2, 2 * row)):
        xs = np.arange(x0 - 0.5 * r_i, x1 + 0.5 * r_i, wd.uniform(rng, "stem_spacing") * 1.5)
        for xb in xs + rng.uniform(0, 0.2):
            line = _stem_line(
                rng, xb, y_row + rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2), -1.0, 1.2
            )
            r = pl.uniform(rng, "stem_radius")
            b.add_tube(line, r, pl, "stem_hsv", M.STEM, b.mesh.new_instance(), M.BARK, sides=8)
            for _ in range(wd.integer(rng, "fruits_behind_per_stem")):
                add_fruit_on(line, r, rng.uniform(z0 - 0.3, z1 + 0.3), r_i, clutter=False)

    for xp in np.arange(-3.0, 3.01, 1.5) + rng.uniform(-0.7, 0.7):  # posts between rows
        verts, tris = M.tube(np.array([[xp, row / 2, -1.5], [xp, row / 2, 2.0]]), 0.025, 8)
        b.mesh.add(
            verts, tris, site.hsv(rng, "structure_hsv"), M.STRUCTURE, structure_inst, M.METAL
        )
    for yp in (-0.25, 0.25):  # heating pipes along the row, near the floor
        verts, tris = M.tube(np.array([[-4.0, yp, -1.05], [4.0, yp, -1.05]]), 0.026, 10)
        b.mesh.add(
            verts, tris, site.hsv(rng, "structure_hsv") * 1.1, M.STRUCTURE, structure_inst, M.METAL
        )
    verts, tris = M.quad(np.array([[-6, -4, -1.2], [6, -4, -1.2], [6, 8, -1.2], [-6, 8, -1.2]]))
    b.mesh.add(verts, tris, site.hsv(rng, "floor_hsv"), M.STRUCTURE, structure_inst, M.MATTE)

    light = drift_light(light_base or sample_light(rng, site), rng)
    if not fruits:
        raise RuntimeError("wide view without fruit")
    # the target fields hold the first fruit for now: `generate` picks the target once it
    # knows what is visible
    return Scene(
        mesh=b.mesh.arrays(),
        camera=camera,
        light=light,
        exposure=float(rng.uniform(0.85, 1.2)),
        view="wide",
        fruits=fruits,
        **_target_fields(fruits[0]),
    )


def _target_fields(f: FruitTruth) -> dict:
    """A scene's single-target ground-truth fields, of fruit `f`."""
    return {
        "target_fruit": f.fruit,
        "target_peduncle": f.peduncle,
        "peduncle_centreline": f.centreline,
        "peduncle_radius": f.radius,
        "cut_point": f.cut_point,
        "cut_axis": f.cut_axis,
        "fruit_centre": f.centre,
        "fruit_top": f.top,
        "fruit_colour": f.colour,
        "peduncle_flat": f.flat,
    }


def with_target(scene: Scene, f: FruitTruth) -> Scene:
    """The scene with `f` as its target fruit (the single-target ground-truth fields)."""
    return replace(scene, **_target_fields(f))
