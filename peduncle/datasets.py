"""The datasets' names, in the order the pipeline writes them (each has ``schemas/<name>.json``)."""

from __future__ import annotations

FRAMES = "frames"  # ingest: one row per synchronised colour+depth frame
INGEST_ERRORS = "ingest_errors"  # ingest: what was skipped and why
SPLITS = "splits"  # build: train/validation/test by recording
ROIS = "rois"  # build: one row per pepper
POINTS = "points"  # build: one row per RoI, its labelled 3D points
DETECTIONS = "detections"  # detect: per RoI and model
GROUND_TRUTH = "ground_truth"  # evaluate: the simulator's truth
METRICS = "metrics"  # evaluate: per trip, model, cultivar, split
POSE_ERRORS = "pose_errors"  # evaluate: per target RoI and model

ALL = (FRAMES, INGEST_ERRORS, SPLITS, ROIS, POINTS, DETECTIONS, GROUND_TRUTH, METRICS, POSE_ERRORS)

# a frame's camera: its size and calibration (what back-projects its pixels), and its pose
CAMERA_COLUMNS = ("width", "height", "fx", "fy", "cx", "cy", "distortion_model", "distortion")
POSE_COLUMNS = ("world_frame", "world_from_camera_rotation", "world_from_camera_translation")
