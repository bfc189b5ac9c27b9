"""One simulated frame with its ground truth; the frames of one recording (a pass along a row)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..config import AnnotationConfig, CameraConfig
from ..roi import Box, mask_box
from . import meshes as M
from . import params as P
from .appearance import VIEWS, Appearance, parse_appearance
from .render import RenderedFrame, annotation_mask, render
from .scene import Scene, sample_light, sample_scene
from .structure import Structure, parse_structure
from .wide import Pass, sample_pass, sample_wide_scene, wide_camera, with_target

MIN_TARGET_PIXELS = 1500  # the robot approaches a fruit it can see
MAX_TRIES = 8
# wide views: a fruit with this many visible pixels is one a labeller outlines (and labels its
# peduncle); a frame shows at least WIDE_MIN_FRUITS of them
WIDE_VISIBLE_FRUIT_PIXELS = 200
WIDE_MIN_FRUITS = 3
WIDE_TARGET_PEDUNCLE_PIXELS = 30  # the target is the largest fruit with this much peduncle


@dataclass
class SimFrame:
    index: int
    rendered: RenderedFrame
    annotation: np.ndarray  # uint8 0 unlabelled / 1 peduncle / 2 negative
    scene: Scene
    target_box: Box  # visible target fruit pixels
    # wide views: every visible fruit (camera frame), each with its peduncle labelled
    fruits: list[dict] = field(default_factory=list)

    def ground_truth(self) -> dict:
        """The frame's ground truth in the camera frame (metres), JSON/Parquet friendly."""
        cam = self.scene.camera
        to_cam = cam.world_to_camera
        axis = self.scene.cut_axis @ cam.rotation
        r = self.rendered
        return {
            "frame_index": self.index,
            "target_fruit_instance": self.scene.target_fruit,
            "target_peduncle_instance": self.scene.target_peduncle,
            "target_box": list(self.target_box),
            "fruit_colour": self.scene.fruit_colour,
            "peduncle_flat": self.scene.peduncle_flat,
            "peduncle_radius_m": self.scene.peduncle_radius,
            "peduncle_centreline": to_cam(self.scene.peduncle_centreline).tolist(),
            "cut_point": to_cam(self.scene.cut_point).tolist(),
            "cut_axis": axis.tolist(),
            "fruit_centre": to_cam(self.scene.fruit_centre).tolist(),
            "fruit_top": to_cam(self.scene.fruit_top).tolist(),
            "camera_rotation_world": cam.rotation.tolist(),
            "camera_position_world": cam.position.tolist(),
            "peduncle_visible_pixels": int(
                (r.instances == self.scene.target_peduncle).sum()
                if self.scene.view == "wide"  # every visible fruit's peduncle is labelled there
                else (self.annotation == 1).sum()
            ),
            "fruit_visible_pixels": int((r.instances == self.scene.target_fruit).sum()),
            # wide views only (close-up rows keep their columns): every visible fruit
            **({"view": "wide", "fruits": self.fruits} if self.scene.view == "wide" else {}),
        }


def view_camera(view: str, camera: CameraConfig | None = None) -> CameraConfig:
    """The colour camera of a view: `camera` (default CameraConfig()) for close-ups; for wide
    views [wide.camera]'s size, intrinsics, depth window and near limit, the rest `camera`'s."""
    if view not in VIEWS:
        raise ValueError(f"view must be one of {', '.join(VIEWS)}, got {view!r}")
    camera = camera or CameraConfig()
    return wide_camera(camera) if view == "wide" else camera


def simulate_frame(
    rng: np.random.Generator,
    cultivar: str,
    site: str,
    index: int = 0,
    camera: CameraConfig | None = None,
    annotation: AnnotationConfig = AnnotationConfig(),
    light=None,
    view: str = "closeup",
    appearance: Appearance | None = None,
    row_pass: Pass | None = None,
    structure: Structure | str | None = None,
) -> SimFrame:
    """Render one close-up of a target fruit (resampling scenes where the fruit is barely
    visible), or with `view="wide"` one wide view of the row (`sim.wide`). `appearance`
    defaults to the view's (`parse_appearance("auto", view)`): none for close-ups.
    `structure` (`sim.structure`: `none`, the default, `fork`, `calyx`, `fork,calyx` or `all`)
    adds the node's fork and the 3D calyx to the plant."""
    camera = view_camera(view, camera)
    look = appearance if appearance is not None else parse_appearance("auto", view)
    plant = parse_structure(structure)
    if view == "wide":
        return _simulate_wide(
            rng, cultivar, site, index, camera, annotation, light, look, row_pass, plant
        )
    cv, st, pl = P.cultivar(cultivar), P.site(site), P.plant()
    for _ in range(MAX_TRIES):
        scene = sample_scene(rng, cv, st, pl, camera, light, plant)
        rendered = render(scene, rng, look)
        box = mask_box(rendered.instances == scene.target_fruit)
        if (
            box is not None
            and (rendered.instances == scene.target_fruit).sum() >= MIN_TARGET_PIXELS
        ):
            break
    else:
        raise RuntimeError(f"no visible target fruit after {MAX_TRIES} scenes ({cultivar}, {site})")
    mask = annotation_mask(
        rendered.parts, rendered.instances, scene.target_peduncle, annotation.peduncle_margin_px
    )
    return SimFrame(index, rendered, mask, scene, box)


def _polygons(mask: np.ndarray, min_area: float = 10.0) -> list[list[int]]:
    """Outer outlines of a mask's parts, as a labeller's polygons: [x0, y0, x1, y1, ...] each."""
    contours, _ = cv2.findContours(
        mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    )
    out = []
    for c in contours:
        if cv2.contourArea(c) >= min_area or len(contours) == 1:
            c = cv2.approxPolyDP(c, 1.0, True)
            out.append([int(v) for v in c.reshape(-1)])
    return out


def _simulate_wide(
    rng: np.random.Generator,
    cultivar: str,
    site: str,
    index: int,
    camera: CameraConfig,
    annotation: AnnotationConfig,
    light,
    look: Appearance,
    row_pass: Pass | None,
    structure: Structure,
) -> SimFrame:
    cv, st, pl = P.cultivar(cultivar), P.site(site), P.plant()
    for _ in range(MAX_TRIES):
        scene = sample_wide_scene(rng, cv, st, pl, camera, light, row_pass, structure=structure)
        rendered = render(scene, rng, look)
        inst = rendered.instances
        n_inst = int(scene.mesh["instance"].max()) + 1
        fruit_px = np.bincount(inst[rendered.parts == M.FRUIT], minlength=n_inst)
        all_px = np.bincount(inst.ravel(), minlength=n_inst)
        visible = [f for f in scene.fruits if fruit_px[f.fruit] >= WIDE_VISIBLE_FRUIT_PIXELS]
        if len(visible) >= WIDE_MIN_FRUITS:
            break
    else:
        raise RuntimeError(f"fewer than {WIDE_MIN_FRUITS} visible fruit in {MAX_TRIES} wide views")
    with_ped = [f for f in visible if all_px[f.peduncle] >= WIDE_TARGET_PEDUNCLE_PIXELS]
    target = max(with_ped or visible, key=lambda f: fruit_px[f.fruit])
    scene = with_target(scene, target)
    mask = annotation_mask(
        rendered.parts,
        inst,
        scene.target_peduncle,
        annotation.peduncle_margin_px,
        positives=[f.peduncle for f in visible],
    )
    to_cam = scene.camera.world_to_camera
    fruits = []
    for f in visible:
        m = inst == f.fruit
        box = mask_box(m)
        fruits.append(
            {
                "fruit_instance": f.fruit,
                "peduncle_instance": f.peduncle,
                "box": list(box),
                "polygons": _polygons(m),
                "fruit_visible_pixels": int(fruit_px[f.fruit]),
                "peduncle_visible_pixels": int(all_px[f.peduncle]),
                "fruit_colour": f.colour,
                "row": f.row,
                "fruit_centre": to_cam(f.centre).tolist(),
                "fruit_top": to_cam(f.top).tolist(),
                "peduncle_centreline": to_cam(f.centreline).tolist(),
                "peduncle_radius_m": f.radius,
                "peduncle_flat": f.flat,
                "cut_point": to_cam(f.cut_point).tolist(),
                "cut_axis": (f.cut_axis @ scene.camera.rotation).tolist(),
            }
        )
    box = mask_box(inst == target.fruit)
    return SimFrame(index, rendered, mask, scene, box, fruits)


def recording_rng(seed: int, cultivar: str, site: str, recording: int) -> np.random.Generator:
    """Independent, reproducible stream per (seed, cultivar, site, recording)."""
    key = [seed, P.cultivar_names().index(cultivar), P.site_names().index(site), recording]
    return np.random.default_rng(np.random.SeedSequence(key))


def simulate_recording(
    seed: int,
    cultivar: str,
    site: str,
    recording: int,
    frames: int,
    camera: CameraConfig | None = None,
    annotation: AnnotationConfig = AnnotationConfig(),
    view: str = "closeup",
    appearance: Appearance | None = None,
    structure: Structure | str | None = None,
) -> Iterator[SimFrame]:
    """Frames of one pass along a row: one fruit approached per frame (close-ups) or one stretch
    of the row per frame at the pass's distance (wide views), the sun drifting slowly; the
    plant's `structure` as in `simulate_frame`."""
    plant = parse_structure(structure)  # a bad value: refused before any frame
    rng = recording_rng(seed, cultivar, site, recording)
    light = sample_light(rng, P.site(site))
    row_pass = sample_pass(rng, P.wide()) if view == "wide" else None
    camera = view_camera(view, camera)
    for i in range(frames):
        frame_rng = np.random.default_rng(rng.integers(0, 2**63))
        yield simulate_frame(
            frame_rng,
            cultivar,
            site,
            i,
            camera,
            annotation,
            light,
            view,
            appearance,
            row_pass,
            plant,
        )
