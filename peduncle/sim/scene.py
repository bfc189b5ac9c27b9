"""Sample one close-up greenhouse scene: the plant around a target fruit, the camera and the light.

World frame: metres, +z up, the crop row along +x, the robot's aisle on the -y side. The target
fruit's centre is the origin. The camera is placed 0.25-0.6 m from the fruit, on the aisle side,
looking at it as the eye-in-hand camera does just before picking.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import CameraConfig
from . import meshes as M
from .params import ParamSet
from .structure import PLAIN, Structure

UP = np.array([0.0, 0.0, 1.0])


@dataclass
class Light:
    sun_dir: np.ndarray  # unit vector towards the sun
    sun_rgb: np.ndarray  # colour times intensity
    ambient_rgb: np.ndarray
    sky_rgb: np.ndarray


@dataclass
class Camera:
    """Pose of the optical frame (x right, y down, z forward) in the world."""

    rotation: np.ndarray  # world-from-camera, columns are the camera axes in the world
    position: np.ndarray
    intrinsics: CameraConfig

    def world_to_camera(self, p: np.ndarray) -> np.ndarray:
        return (np.asarray(p) - self.position) @ self.rotation


@dataclass
class FruitTruth:
    """One fruit of a wide view and its peduncle (world frame, metres)."""

    fruit: int  # instance ids
    peduncle: int
    centre: np.ndarray
    top: np.ndarray
    centreline: np.ndarray  # fruit end first
    radius: float  # of the peduncle
    cut_point: np.ndarray
    cut_axis: np.ndarray  # unit, pointing away from the fruit
    colour: str
    flat: bool
    row: int  # 0: the row in front of the camera, 1, 2: the rows behind


def cut_of(curve: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The true cut of a peduncle: its centreline's midpoint by arc length, and the unit tangent
    there (pointing away from the fruit)."""
    s = M.arc_length(curve)
    i = int(np.searchsorted(s, s[-1] / 2))
    return curve[i], _unit(curve[min(i + 1, len(curve) - 1)] - curve[max(i - 1, 0)])


@dataclass
class Scene:
    mesh: dict[str, np.ndarray]
    camera: Camera
    light: Light
    target_fruit: int  # instance ids
    target_peduncle: int
    peduncle_centreline: np.ndarray  # world, fruit end first
    peduncle_radius: float
    cut_point: np.ndarray  # world
    cut_axis: np.ndarray  # world, unit, pointing away from the fruit
    fruit_centre: np.ndarray
    fruit_top: np.ndarray
    fruit_colour: str
    peduncle_flat: bool
    exposure: float
    view: str = "closeup"
    fruits: list[FruitTruth] = field(default_factory=list)  # wide views: every fruit


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def drift_light(light: Light, rng: np.random.Generator) -> Light:
    """A recording's light as one frame sees it: the sun's direction and colour and the ambient
    drift a little from frame to frame."""
    return Light(
        sun_dir=_unit(light.sun_dir + rng.normal(0, 0.05, 3)),
        sun_rgb=light.sun_rgb * rng.uniform(0.85, 1.15),
        ambient_rgb=light.ambient_rgb * rng.uniform(0.9, 1.1),
        sky_rgb=light.sky_rgb,
    )


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of two 3-vectors, the same arithmetic without its overhead."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _jitter_colours(
    rng: np.random.Generator, base: np.ndarray, n: int, amount: float
) -> np.ndarray:
    """Per-vertex colour texture: multiplicative noise around a base colour."""
    noise = 1.0 + amount * rng.standard_normal((n, 1)) + 0.5 * amount * rng.standard_normal((n, 3))
    return np.clip(base[None, :] * noise, 0.0, 1.0)


def _sagging(node: np.ndarray, d: np.ndarray, length: float, sag: np.ndarray, n: int) -> np.ndarray:
    """`n` points of a stalk leaving `node` along `d`, its tip `sag` lower (a cubic Bezier)."""
    controls = np.stack(
        [node, node + d * length / 3, node + d * 2 * length / 3 + sag / 2, node + d * length + sag]
    )
    return M.bezier(controls, n)


class SceneBuilder:
    fruit_grid = (40, 26)  # a fruit mesh's vertices around and from top to bottom
    branch_grid = (16, 8)  # a branch tube's points along it and sides around it
    sepal_grid = (6, 3)  # a sepal's vertices along and across it
    calyx_cup_grid = (6, 12)  # the calyx cup's rings along the peduncle and sides around it

    def __init__(
        self, rng: np.random.Generator, cultivar: ParamSet, site: ParamSet, plant: ParamSet
    ):
        self.rng, self.cv, self.site, self.plant = rng, cultivar, site, plant
        self.mesh = M.SceneMesh()
        self.calyx_rgb: dict[int, np.ndarray] = {}  # fruit instance -> its painted calyx colour

    # ---- plant parts -------------------------------------------------------------------------
    def add_tube(
        self,
        centre: np.ndarray,
        radius,
        colour_key: ParamSet,
        key: str,
        part: int,
        instance: int,
        material: int,
        sides: int = 10,
    ) -> None:
        verts, tris = M.tube(centre, radius, sides)
        base = colour_key.hsv(self.rng, key)
        # colour varies slowly along the tube (older tissue browner/darker) plus texture
        along = np.repeat(np.linspace(0, 1, len(centre)), sides)[:, None]
        drift = 1.0 + 0.15 * (along - 0.5) * self.rng.uniform(-1, 1)
        albedo = _jitter_colours(self.rng, base, len(verts), 0.06) * drift
        self.mesh.add(verts, tris, np.clip(albedo, 0, 1), part, instance, material)

    def add_leaf(
        self,
        origin: np.ndarray,
        direction: np.ndarray,
        length: float | None = None,
        instance: int | None = None,
    ) -> None:
        rng, pl = self.rng, self.plant
        length = length or pl.uniform(rng, "leaf_length")
        width = length * pl.uniform(rng, "leaf_width_ratio")
        local, tris, across = M.leaf(
            length, width, droop=rng.uniform(0.05, 0.45), cup=rng.uniform(-0.25, 0.35)
        )
        # orient: midrib along `direction`, blade face tilted randomly about it
        d = _unit(direction)
        side = _cross3(d, UP)
        side = _unit(side) if np.linalg.norm(side) > 1e-6 else np.array([1.0, 0.0, 0.0])
        roll = rng.uniform(-0.9, 0.9)
        normal = _cross3(side, d)
        side_r = np.cos(roll) * side + np.sin(roll) * normal
        normal_r = _cross3(side_r, d)
        rot = np.column_stack([d, side_r, normal_r])
        verts = local @ rot.T + origin
        base = pl.hsv(rng, "leaf_hsv")
        albedo = _jitter_colours(rng, base, len(verts), 0.07)
        albedo *= (1.0 + 0.25 * np.exp(-((across / 0.15) ** 2)))[:, None]  # lighter midrib
        if rng.random() < 0.25:  # a yellowing or spotted leaf
            albedo *= np.array([1.25, 1.1, 0.7])
        self.mesh.add(
            verts,
            tris,
            np.clip(albedo, 0, 1),
            M.LEAF,
            instance or self.mesh.new_instance(),
            M.LEAF_SURFACE,
            uv=local[:, :2],  # along and across the midrib, before bending: the leaf texture's
        )

    def add_fruit(
        self, centre: np.ndarray, axis: np.ndarray, colour: str | None = None
    ) -> tuple[int, M.FruitShape, np.ndarray, np.ndarray, str]:
        """A fruit hanging with its top along `axis`; returns (instance, shape, top point, rotation, colour)."""
        rng, cv = self.rng, self.cv
        shape = M.FruitShape(
            radius=cv.uniform(rng, "fruit_radius"),
            height=cv.uniform(rng, "fruit_height"),
            lobes=int(cv.choice(rng, "fruit_lobes")),
            lobe_depth=cv.uniform(rng, "fruit_lobe_depth"),
            blockiness=cv.uniform(rng, "fruit_blockiness"),
            taper=cv.uniform(rng, "fruit_taper"),
            phase=rng.uniform(0, 2 * np.pi),
            dimple=0.0,
        )
        shape = M.FruitShape(**{**shape.__dict__, "dimple": rng.uniform(0.08, 0.2) * shape.radius})
        verts, tris, polar = M.fruit(shape, *self.fruit_grid)
        rot = M.rotation_from_z(axis, spin=rng.uniform(0, 2 * np.pi))
        if colour is None:
            mix = cv["colour_mix"]
            names = list(mix)
            colour = names[
                int(rng.choice(len(names), p=np.array([mix[k] for k in names]) / sum(mix.values())))
            ]
        base = cv.hsv(rng, f"{colour}_hsv")
        albedo = _jitter_colours(rng, base, len(verts), 0.04)
        if colour == "turning":  # patches of green left on a ripening fruit
            green = cv.hsv(rng, "green_hsv")
            blend = (np.sin(verts[:, 0] * 80 + rng.uniform(0, 6)) * np.cos(verts[:, 1] * 70) > 0.2)[
                :, None
            ]
            albedo = np.where(blend, green, albedo)
        # calyx: a green star around the top hollow
        theta = np.arctan2(verts[:, 1], verts[:, 0])
        star = 0.38 + 0.16 * np.abs(np.cos(2.5 * theta + rng.uniform(0, np.pi)))
        calyx = polar < star * rng.uniform(0.8, 1.2)
        calyx_rgb = cv.hsv(rng, "calyx_hsv")
        albedo[calyx] = _jitter_colours(rng, calyx_rgb, int(calyx.sum()), 0.08)
        tri_calyx = calyx[tris].all(axis=1)
        material = np.where(tri_calyx, M.MATTE, M.WAX).astype(np.uint8)
        inst = self.mesh.new_instance()
        self.mesh.add(verts @ rot.T + centre, tris, albedo, M.FRUIT, inst, material)
        self.calyx_rgb[inst] = calyx_rgb
        top = rot @ M.fruit_top(shape) + centre
        return inst, shape, top, rot, colour

    def add_calyx(
        self,
        fruit: int,
        shape: M.FruitShape,
        top: np.ndarray,
        rot: np.ndarray,
        curve: np.ndarray,
        ped_radius: float,
    ) -> None:
        """The calyx in 3D: a cup clasping the peduncle's base and 5-7 sepals spread over the
        fruit's top, as on a real pepper, where the peduncle widens into the calyx rather than
        leaving a bare fruit. Fruit tissue: part FRUIT and the fruit's own instance (as the
        calyx painted on the fruit), in the painted calyx's colour."""
        rng, pl = self.rng, self.plant
        base_rgb = self.calyx_rgb.get(fruit)
        if base_rgb is None:
            base_rgb = self.cv.hsv(rng, "calyx_hsv")
        centre = top - rot @ M.fruit_top(shape)
        # the cup: a cone along the peduncle's first millimetres, from the hollow's bottom (the
        # peduncle starts 4 mm inside it) to `calyx_cup_height` above it, always enclosing the
        # peduncle's swollen base
        s = M.arc_length(curve)
        n_ring, sides = self.calyx_cup_grid
        reach = 0.004 + pl.uniform(rng, "calyx_cup_height")
        cup_r = ped_radius * pl.uniform(rng, "calyx_cup_radius")
        along = np.linspace(0.002, min(reach, 0.6 * s[-1]), n_ring)
        line = np.column_stack([np.interp(along, s, curve[:, k]) for k in range(3)])
        t = along / s[-1]
        ped_r = ped_radius * (1.0 + 0.35 * np.exp(-t / 0.08)) * 1.06 + 0.0005
        frac = (along - along[0]) / max(along[-1] - along[0], 1e-9)
        radius = np.maximum(ped_r, cup_r * (1.0 - frac) ** 1.5 + ped_r * frac)
        verts, tris = M.tube(line, radius, sides)
        albedo = _jitter_colours(rng, base_rgb, len(verts), 0.08)
        self.mesh.add(verts, tris, albedo, M.FRUIT, fruit, M.MATTE)
        # the sepals, from the cup's rim outwards over the shoulders
        n = pl.integer(rng, "sepals")
        n_u, n_v = self.sepal_grid
        tris = M.grid_triangles(n_u, n_v)
        phase = rng.uniform(0, 2 * np.pi)
        base = max(0.8 * cup_r, 0.003)
        for k in range(n):
            az = phase + 2 * np.pi * (k + rng.uniform(-0.15, 0.15)) / n
            tip = max(pl.uniform(rng, "sepal_reach") * shape.radius, base + 0.004)
            # wide enough at the base that neighbouring sepals join into the cup
            half = max(0.5 * pl.uniform(rng, "sepal_width"), np.pi * base / n)
            local = M.sepal(
                shape,
                az,
                base,
                tip,
                half,
                pl.uniform(rng, "sepal_lift"),
                pl.uniform(rng, "sepal_curl"),
                n_u,
                n_v,
            )
            albedo = _jitter_colours(rng, base_rgb, len(local), 0.08)
            self.mesh.add(local @ rot.T + centre, tris, albedo, M.FRUIT, fruit, M.MATTE)

    def add_fork(self, node: np.ndarray, ped_radius: float, fruit_top: np.ndarray) -> None:
        """The node's other shoots: a pepper shoot forks at every fruit node, the fruit hanging
        in the fork, so besides the branch the peduncle joins, shoots about as thick as the
        peduncle leave the node, some sagging under their leaf (not down into the fruit)."""
        rng, pl = self.rng, self.plant
        away = node - fruit_top
        away[2] = 0.0
        away_az = np.arctan2(away[1], away[0]) if np.linalg.norm(away) > 1e-6 else 0.0
        for _ in range(pl.integer(rng, "fork_shoots")):
            el = np.radians(pl.uniform(rng, "fork_elevation"))
            az = rng.uniform(0, 2 * np.pi)
            if el < 0:  # a drooping shoot hangs away from the fruit
                az = away_az + rng.uniform(-0.5, 0.5) * np.pi
            d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            length = pl.uniform(rng, "fork_length")
            sag = np.array([0.0, 0.0, -rng.uniform(0.0, 0.3) * length])
            line = _sagging(node, d, length, sag, 12)
            # swollen at the node, thinner towards the tip
            radius = ped_radius * pl.uniform(rng, "fork_radius") * np.linspace(1.15, 0.85, 12)
            self.add_tube(line, radius, pl, "stem_hsv", M.STEM, self.mesh.new_instance(), M.BARK)
            if rng.random() < pl["fork_leaf_probability"]:
                self.add_leaf(line[-1], line[-1] - line[-3] + rng.normal(0, 0.3, 3))

    def peduncle_curve(
        self,
        top: np.ndarray,
        fruit_axis: np.ndarray,
        shape: M.FruitShape,
        towards: np.ndarray,
        flat: bool,
    ) -> tuple[np.ndarray, float]:
        """Curved peduncle centreline from the fruit top, of the cultivar's length."""
        rng, cv = self.rng, self.cv
        length = cv.uniform(rng, "peduncle_length")
        radius = cv.uniform(rng, "peduncle_radius")
        up = _unit(fruit_axis)
        horiz = towards - np.dot(towards, up) * up
        horiz = _unit(horiz) if np.linalg.norm(horiz) > 1e-6 else M._perpendicular(up)
        side = np.cross(up, horiz)
        bow = cv.uniform(rng, "peduncle_curvature") * rng.choice([-1, 1])
        start = top + up * 0.3 * shape.dimple
        lift = shape.dimple + radius * 1.2  # a flat peduncle must clear the fruit's shoulder
        lean = cv.uniform(rng, "peduncle_lean")

        def controls(scale: float) -> np.ndarray:
            if flat:  # lies over the fruit's top first, then rises towards the branch
                offsets = [
                    horiz * 0.45 * scale + up * lift,
                    (horiz * 0.8 + up * 0.15 + side * bow * 0.3) * scale + up * lift,
                    (horiz * 0.95 + up * 0.55 + side * bow * 0.2) * scale,
                ]
            else:
                offsets = [
                    (up * 0.4 + side * bow * 0.5) * scale,
                    (up * 0.75 + horiz * lean * 0.5 + side * bow * 0.6) * scale,
                    (up * 0.9 + horiz * lean + side * bow * 0.2) * scale,
                ]
            return np.stack([start] + [start + o for o in offsets])

        scale = length
        for _ in range(3):  # a few fixed-point steps bring the arc length to `length`
            scale *= length / M.arc_length(M.bezier(controls(scale), 40))[-1]
        curve = M.bezier(controls(scale), 28)
        # the peduncle starts inside the fruit's hollow so no gap shows
        curve = np.concatenate([[top - up * 0.004], curve])
        return curve, radius

    def add_peduncle(self, curve: np.ndarray, radius: float) -> int:
        n = len(curve)
        # thicker where it meets the fruit (the calyx swelling) and the branch
        t = np.linspace(0, 1, n)
        r = radius * (1.0 + 0.35 * np.exp(-t / 0.08) + 0.15 * np.exp(-(1 - t) / 0.1))
        r *= 1.0 + 0.05 * np.sin(t * self.rng.uniform(10, 25))
        inst = self.mesh.new_instance()
        self.add_tube(curve, r, self.cv, "peduncle_hsv", M.PEDUNCLE, inst, M.BARK)
        return inst

    def add_petiole_leaf(self, node: np.ndarray, direction: np.ndarray) -> None:
        """A leaf stalk from a node, sagging under its leaf: a thin green tube like a peduncle."""
        rng, pl = self.rng, self.plant
        length = pl.uniform(rng, "petiole_length")
        d = _unit(direction)
        sag = np.array([0.0, 0.0, -rng.uniform(0.1, 0.5) * length])
        line = _sagging(node, d, length, sag, 10)
        radius = pl.uniform(rng, "petiole_radius") * np.linspace(1.2, 0.8, len(line))
        self.add_tube(line, radius, pl, "stem_hsv", M.LEAF, self.mesh.new_instance(), M.BARK, 8)
        self.add_leaf(line[-1], line[-1] - line[-3] + rng.normal(0, 0.3, 3))

    def add_branch(
        self, start: np.ndarray, end: np.ndarray, radius: float, extend: float = 0.0
    ) -> np.ndarray:
        """A slightly sagging branch from `start` to `end`, optionally continuing past `end`."""
        d = end - start
        tip = end + _unit(d) * extend if extend > 0 else end
        points, sides = self.branch_grid
        t = np.linspace(0, 1, points)[:, None]
        line = start + (tip - start) * t
        # sag between the stem and `end` only, so the branch still passes through `end`
        t_end = np.linalg.norm(d) / max(np.linalg.norm(tip - start), 1e-9)
        line[:, 2] += self.rng.uniform(-0.03, 0.03) * np.sin(np.pi * np.clip(t[:, 0] / t_end, 0, 1))
        self.add_tube(
            line, radius, self.plant, "stem_hsv", M.STEM, self.mesh.new_instance(), M.BARK, sides
        )
        return tip


def sample_scene(
    rng: np.random.Generator,
    cultivar: ParamSet,
    site: ParamSet,
    plant: ParamSet,
    camera_cfg: CameraConfig,
    light_base: Light | None = None,
    structure: Structure = PLAIN,
) -> Scene:
    """One scene: target fruit and peduncle, its plant, neighbours, occluders, background, camera.
    `structure` adds the node's fork and the 3D calyx (opt-in, `sim.structure`): off, neither
    draws a random number, so the scene is the one without them."""
    b = SceneBuilder(rng, cultivar, site, plant)
    pl = plant

    # -- the target: fruit hanging near the stem, peduncle up to a branch or the stem
    fruit_axis = _unit(UP + rng.normal(0, 0.18, 3) * np.array([1, 1, 0]))
    colour = None
    target, shape, top, target_rot, colour = b.add_fruit(np.zeros(3), fruit_axis, colour)
    stem_az = np.radians(rng.uniform(25, 155))  # the row centre lies behind the fruit (+y)
    stem_r = pl.uniform(rng, "stem_radius")
    stem_dist = shape.radius + stem_r + rng.uniform(0.0, 0.06)  # fruit often rest on the stem
    stem_xy = stem_dist * np.array([np.cos(stem_az), np.sin(stem_az)])
    towards_stem = np.array([stem_xy[0], stem_xy[1], 0.0])
    flat = bool(rng.random() < cultivar["peduncle_flat_probability"])
    curve, ped_radius = b.peduncle_curve(top, fruit_axis, shape, towards_stem, flat)
    target_ped = b.add_peduncle(curve, ped_radius)
    if structure.calyx:
        b.add_calyx(target, shape, top, target_rot, curve, ped_radius)

    # the main stem, gently leaning and wavy
    zs = np.linspace(-0.6, 0.6, 24)
    wobble = rng.normal(0, 0.006, (2,)) * zs[:, None] * 8 + 0.004 * np.sin(
        zs[:, None] * rng.uniform(5, 12, 2)
    )
    stem_line = np.column_stack([stem_xy[0] + wobble[:, 0], stem_xy[1] + wobble[:, 1], zs])
    b.add_tube(stem_line, stem_r, pl, "stem_hsv", M.STEM, b.mesh.new_instance(), M.BARK, sides=12)

    def stem_at(z: float) -> np.ndarray:
        return np.array([np.interp(z, zs, stem_line[:, 0]), np.interp(z, zs, stem_line[:, 1]), z])

    # the peduncle ends on a side branch (or right on the stem)
    ped_end = curve[-1]
    branch_r = pl.uniform(rng, "branch_radius")
    if rng.random() < 0.35:
        # join the stem: extend the curve to the stem surface with a short bridge
        node = stem_at(ped_end[2] + rng.uniform(0.0, 0.02))
        b.add_branch(node, ped_end, max(branch_r, ped_radius * 1.1))
    else:
        node = stem_at(ped_end[2] - rng.uniform(-0.01, 0.04))
        tip = b.add_branch(node, ped_end, branch_r, extend=rng.uniform(0.02, 0.10))
        b.add_leaf(tip, _unit(tip - node) + np.array([0, 0, rng.uniform(-0.5, 0.3)]))
    if structure.fork:
        b.add_fork(ped_end, ped_radius, top)

    # the node the peduncle hangs from carries leaves on petioles, and a leaf may rest on the
    # fruit's shoulder: real clutter right where the peduncle is, so that neither a tube's shape
    # nor the place above the fruit top alone gives the peduncle away
    for _ in range(pl.integer(rng, "node_petioles")):
        az = rng.uniform(0, 2 * np.pi)
        b.add_petiole_leaf(ped_end, np.array([np.cos(az), np.sin(az), rng.uniform(-0.9, 0.5)]))
    if rng.random() < pl["shoulder_leaf_probability"]:
        az = rng.uniform(0, 2 * np.pi)
        side = np.array([np.cos(az), np.sin(az), 0.0])
        b.add_leaf(  # from beside the top, across it
            top
            + side * rng.uniform(0.3, 1.0) * shape.radius
            + fruit_axis * rng.uniform(0.005, 0.03),
            -side + rng.normal(0, 0.3, 3) * np.array([1, 1, 0]) + np.array([0, 0, -0.1]),
            length=pl.uniform(rng, "leaf_length") * 0.8,
        )

    # side branches with leaves, and leaves on the stem
    for _ in range(pl.integer(rng, "plant_leaves")):
        z = rng.uniform(-0.35, 0.45)
        az = rng.uniform(0, 2 * np.pi)
        out = np.array([np.cos(az), np.sin(az), rng.uniform(-0.2, 0.6)])
        origin = stem_at(z)
        if rng.random() < 0.4:
            origin = b.add_branch(
                origin, origin + _unit(out) * rng.uniform(0.04, 0.15), branch_r * 0.8
            )
        b.add_leaf(origin, out + rng.normal(0, 0.3, 3))

    # neighbouring fruits, each with its own peduncle (unlabelled in annotations)
    for _ in range(pl.integer(rng, "neighbour_fruits")):
        for _try in range(6):
            c = np.array(
                [rng.uniform(-0.22, 0.22), rng.uniform(-0.05, 0.2), rng.uniform(-0.3, 0.3)]
            )
            if np.linalg.norm(c[[0, 2]]) > 0.11 + 2 * shape.radius * 0.5:
                break
        axis = _unit(UP + rng.normal(0, 0.25, 3) * np.array([1, 1, 0]))
        nfruit, nshape, ntop, nrot, _ = b.add_fruit(c, axis)
        to_stem = stem_at(c[2]) - c
        ncurve, nrad = b.peduncle_curve(ntop, axis, nshape, to_stem, bool(rng.random() < 0.2))
        b.add_peduncle(ncurve, nrad)
        if structure.calyx:
            b.add_calyx(nfruit, nshape, ntop, nrot, ncurve, nrad)
        b.add_branch(stem_at(ncurve[-1][2]), ncurve[-1], branch_r)
        if structure.fork:
            b.add_fork(ncurve[-1], nrad, ntop)

    # -- camera: on the aisle side, 0.25-0.6 m away, looking at the fruit's upper half
    dist = rng.uniform(0.25, 0.6)
    az = np.radians(-90 + rng.uniform(-38, 38))
    el = np.radians(rng.uniform(-15, 20))
    look = np.array([0, 0, rng.uniform(0.0, 0.45) * shape.height]) + rng.normal(0, 0.012, 3)
    # `dist` is from the fruit's centre; the camera aims a little above it, at `look`
    cam_pos = dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    fwd = _unit(look - cam_pos)
    right = _unit(np.cross(fwd, UP))
    down = np.cross(fwd, right)
    roll = np.radians(rng.uniform(-12, 12))
    right, down = (
        np.cos(roll) * right + np.sin(roll) * down,
        -np.sin(roll) * right + np.cos(roll) * down,
    )
    camera = Camera(np.stack([right, down, fwd], axis=1), cam_pos, camera_cfg)

    # -- occluding leaves between the camera and the peduncle ("often occluding")
    mid = curve[len(curve) // 2]
    n_occ = int(rng.random() < pl["occluder_probability"]) + int(rng.random() < 0.25)
    for _ in range(n_occ):
        frac = rng.uniform(0.15, 0.6)
        p = mid + (cam_pos - mid) * frac * 0.5
        lateral = right * rng.uniform(-0.05, 0.05) + UP * rng.uniform(-0.04, 0.05)
        b.add_leaf(
            p + lateral - right * 0.05,
            right + rng.normal(0, 0.5, 3),
            length=pl.uniform(rng, "leaf_length") * 0.8,
        )

    # -- background: the canopy behind the fruit fills the view (leaves placed along camera rays
    # beyond the plant), stems and fruit of the rows behind
    row = site.uniform(rng, "row_spacing")
    k = camera_cfg
    for _ in range(pl.integer(rng, "background_leaves")):
        px = np.array([rng.uniform(-0.1, 1.1) * k.width, rng.uniform(-0.1, 1.1) * k.height])
        ray = camera.rotation @ np.array([(px[0] - k.cx) / k.fx, (px[1] - k.cy) / k.fy, 1.0])
        depth = dist + rng.choice(
            [rng.uniform(0.08, 0.35), rng.uniform(0.35, row), rng.uniform(row, 2 * row)]
        )
        b.add_leaf(
            cam_pos + ray * depth,
            rng.normal(0, 1, 3) + np.array([0, 0, 0.3]),
            length=pl.uniform(rng, "leaf_length") * rng.uniform(0.8, 1.4),
        )
    for _ in range(int(rng.integers(4, 9))):
        x = rng.uniform(-0.9, 0.9)
        y = rng.choice([0.25, row, row + 0.25]) + rng.uniform(-0.05, 0.05)
        line = np.column_stack([np.full(8, x), np.full(8, y), np.linspace(-1.0, 0.9, 8)])
        line[:, :2] += rng.normal(0, 0.01, (8, 2))
        b.add_tube(
            line,
            pl.uniform(rng, "stem_radius"),
            pl,
            "stem_hsv",
            M.STEM,
            b.mesh.new_instance(),
            M.BARK,
            sides=8,
        )
        if rng.random() < 0.5:
            fc = np.array([x + rng.uniform(-0.08, 0.08), y - 0.05, rng.uniform(-0.5, 0.5)])
            b.add_fruit(fc, _unit(UP + rng.normal(0, 0.2, 3)))
    structure_inst = b.mesh.new_instance()
    for x in np.arange(-2.0, 2.01, 1.0) + rng.uniform(-0.5, 0.5):  # posts between rows
        line = np.array([[x, row / 2, -1.0], [x, row / 2, 1.5]])
        verts, tris = M.tube(line, 0.025, 8)
        b.mesh.add(
            verts, tris, site.hsv(rng, "structure_hsv"), M.STRUCTURE, structure_inst, M.METAL
        )
    for y in (-0.12, 0.12):  # heating pipes along the row, near the floor
        line = np.array([[-3.0, y, -0.85], [3.0, y, -0.85]])
        verts, tris = M.tube(line, 0.026, 10)
        b.mesh.add(
            verts, tris, site.hsv(rng, "structure_hsv") * 1.1, M.STRUCTURE, structure_inst, M.METAL
        )
    if rng.random() < pl["wire_probability"]:  # the string the plant is trained on
        line = (
            np.array([stem_xy[0] + 0.012, stem_xy[1], -0.6]),
            np.array([stem_xy[0] + rng.uniform(-0.03, 0.03), stem_xy[1], 1.2]),
        )
        verts, tris = M.tube(np.stack(line), 0.0012, 6)
        b.mesh.add(verts, tris, np.array([0.85, 0.85, 0.8]), M.STRUCTURE, structure_inst, M.MATTE)
    floor = np.array([[-5, -5, -1.0], [5, -5, -1.0], [5, 8, -1.0], [-5, 8, -1.0]])
    verts, tris = M.quad(floor)
    b.mesh.add(verts, tris, site.hsv(rng, "floor_hsv"), M.STRUCTURE, structure_inst, M.MATTE)

    # -- light: sun (direction and colour by site, drifting per frame) and sky ambient
    light = drift_light(light_base or sample_light(rng, site), rng)

    # ground truth of the cut: the middle of the peduncle by arc length, axis along it
    s = M.arc_length(curve)
    i = int(np.searchsorted(s, s[-1] / 2))
    axis = _unit(curve[min(i + 1, len(curve) - 1)] - curve[max(i - 1, 0)])
    return Scene(
        mesh=b.mesh.arrays(),
        camera=camera,
        light=light,
        target_fruit=target,
        target_peduncle=target_ped,
        peduncle_centreline=curve,
        peduncle_radius=ped_radius,
        cut_point=curve[i],
        cut_axis=axis,
        fruit_centre=np.zeros(3),
        fruit_top=top,
        fruit_colour=colour,
        peduncle_flat=flat,
        exposure=float(rng.uniform(0.85, 1.2)),
    )


def sample_light(rng: np.random.Generator, site: ParamSet) -> Light:
    el = np.radians(site.uniform(rng, "sun_elevation"))
    az = rng.uniform(0, 2 * np.pi)
    sun_dir = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return Light(
        sun_dir=sun_dir,
        sun_rgb=site.hsv(rng, "sun_hsv") * site.uniform(rng, "sun_intensity"),
        ambient_rgb=site.hsv(rng, "ambient_hsv") * site.uniform(rng, "ambient_intensity"),
        sky_rgb=site.hsv(rng, "sky_hsv"),
    )
