"""One simulated frame with its ground truth; the frames of one recording (a pass along a row)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from ..config import AnnotationConfig, CameraConfig
from ..roi import Box, mask_box
from . import params as P
from .render import RenderedFrame, annotation_mask, render
from .scene import Scene, sample_light, sample_scene

MIN_TARGET_PIXELS = 1500  # the robot approaches a fruit it can see
MAX_TRIES = 8


@dataclass
class SimFrame:
    index: int
    rendered: RenderedFrame
    annotation: np.ndarray  # uint8 0 unlabelled / 1 peduncle / 2 negative
    scene: Scene
    target_box: Box  # visible target fruit pixels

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
            "peduncle_visible_pixels": int((self.annotation == 1).sum()),
            "fruit_visible_pixels": int((r.instances == self.scene.target_fruit).sum()),
        }


def simulate_frame(
    rng: np.random.Generator,
    cultivar: str,
    site: str,
    index: int = 0,
    camera: CameraConfig = CameraConfig(),
    annotation: AnnotationConfig = AnnotationConfig(),
    light=None,
) -> SimFrame:
    """Render one close-up of a target fruit; resample scenes where the fruit is barely visible."""
    cv, st, pl = P.cultivar(cultivar), P.site(site), P.plant()
    for _ in range(MAX_TRIES):
        scene = sample_scene(rng, cv, st, pl, camera, light)
        rendered = render(scene, rng)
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
    camera: CameraConfig = CameraConfig(),
    annotation: AnnotationConfig = AnnotationConfig(),
) -> Iterator[SimFrame]:
    """Frames of one pass along a row: one fruit approached per frame, the sun drifting slowly."""
    rng = recording_rng(seed, cultivar, site, recording)
    light = sample_light(rng, P.site(site))
    for i in range(frames):
        frame_rng = np.random.default_rng(rng.integers(0, 2**63))
        yield simulate_frame(frame_rng, cultivar, site, i, camera, annotation, light)
