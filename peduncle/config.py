"""One typed configuration for the whole pipeline.

Every parameter of the method (blueprint: RoI, 3D peduncle box, filtering, clustering) lives here,
with the study's values as defaults. Each block validates itself on creation, so a bad value fails
before any work starts; values are coerced and type-checked by pydantic (``camera.width=640.7``
or ``camera.fx=abc`` is an error naming the field). A `PipelineConfig` is loaded from TOML, then
``PEDUNCLE_<SECTION>__<FIELD>`` environment variables, then ``section.field=value`` strings (the
command line's ``--set``; ``a,b`` for a list).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

DEFAULT_STORAGE = "storage"
STORAGE_ENV = "PEDUNCLE_STORAGE"
ENV_PREFIX = "PEDUNCLE_"  # PEDUNCLE_<SECTION>__<FIELD>=value: a config override


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")


def _within(name: str, value: float, low: float, high: float) -> None:
    if not low <= value <= high:  # NaN fails too
        raise ValueError(f"{name} must be between {low:g} and {high:g}, got {value!r}")


@dataclass(frozen=True)
class CameraConfig:
    """Eye-in-hand RGB-D camera (RealSense D435-like colour intrinsics at 640x480)."""

    width: int = 640
    height: int = 480
    fx: float = 615.0
    fy: float = 615.0
    cx: float = 320.0
    cy: float = 240.0
    min_depth_m: float = 0.105  # below this the stereo matcher returns nothing
    max_depth_m: float = 3.0
    # depth noise sigma = depth_noise_k * z^2 (stereo error grows with the square of range)
    depth_noise_k: float = 0.004
    # the simulated stereo matcher's window in colour pixels (odd; 1 = off): it smooths depth
    # and fattens near objects. About 7 depth-imager pixels: a D435's depth at 640x480 has fx
    # near 385 against the colour camera's 615, so one depth pixel spans 1.6 colour pixels.
    depth_window_px: int = 11

    def __post_init__(self) -> None:
        for f in ("width", "height", "fx", "fy", "min_depth_m", "max_depth_m"):
            _positive(f"camera.{f}", getattr(self, f))
        if self.min_depth_m >= self.max_depth_m:
            raise ValueError("camera.min_depth_m must be below camera.max_depth_m")
        if self.depth_window_px < 1 or self.depth_window_px % 2 == 0:
            raise ValueError("camera.depth_window_px must be an odd number >= 1")
        if self.depth_noise_k < 0:
            raise ValueError("camera.depth_noise_k must be >= 0")

    @property
    def k(self) -> tuple[float, ...]:
        """Row-major 3x3 intrinsic matrix, as CameraInfo.k."""
        return (self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class RoiConfig:
    """2D region of interest: same size as the pepper box, shifted up by half its height."""

    shift_up_fraction: float = 0.5  # of the pepper box height
    scale: float = 1.0  # RoI size relative to the pepper box

    def __post_init__(self) -> None:
        # a RoI far off its pepper finds no peduncle: build would replace every RoI with none
        _within("roi.shift_up_fraction", self.shift_up_fraction, -1.0, 2.0)
        _within("roi.scale", self.scale, 0.1, 4.0)


@dataclass(frozen=True)
class PeduncleBoxConfig:
    """3D peduncle box above the detected pepper."""

    h_offset_m: float = 0.050  # average peduncle length of the cultivars: box spans max_h +/- this

    def __post_init__(self) -> None:
        _positive("peduncle_box.h_offset_m", self.h_offset_m)


@dataclass(frozen=True)
class FilterConfig:
    """Post-filter of the study (steps 1-5), shared by both detectors."""

    threshold: float = 0.5
    cluster_tolerance_m: float = 0.003
    min_cluster_points: int = 5
    max_cluster_points: int = 25_000
    threshold_grid_size: int = 50  # thresholds for the PR curve after filtering

    def __post_init__(self) -> None:
        _within("filter.threshold", self.threshold, 0.0, 1.0)  # every detector scores in 0..1
        _positive("filter.cluster_tolerance_m", self.cluster_tolerance_m)
        if not 1 <= self.min_cluster_points <= self.max_cluster_points:
            raise ValueError("filter: need 1 <= min_cluster_points <= max_cluster_points")
        # each threshold keeps an array per RoI: a million would exhaust memory, not refine
        _within("filter.threshold_grid_size", self.threshold_grid_size, 2, 10_000)


@dataclass(frozen=True)
class PoseConfig:
    """Cutting pose, and the robot's earlier heuristic for comparison."""

    heuristic_height_m: float = 0.020  # the old rule cuts this far straight above the fruit's top
    # the camera sees the fruit's front: its top lies behind the visible points' centre, by this
    # many fruit radii along the view (0.5 chosen on the development trip 2026-03-02: median
    # 11 mm from the true top, against 24 mm at the visible centre and 19 mm at a full radius)
    heuristic_push_radii: float = 0.5

    def __post_init__(self) -> None:
        _positive("pose.heuristic_height_m", self.heuristic_height_m)
        if self.heuristic_push_radii < 0:
            raise ValueError("pose.heuristic_push_radii must be >= 0")


@dataclass(frozen=True)
class IngestConfig:
    """Reading recordings: topic names (None = default, then discovery by schema) and pairing."""

    colour_topic: str | None = None
    depth_topic: str | None = None
    info_topic: str | None = None
    pair_tolerance_ms: float = 20.0  # colour/depth stamps paired when this close
    # an image whose header claims more pixels is refused before anything is allocated
    max_image_pixels: int = 50_000_000
    # an optional allow-list of cultivars a recording may name (a typo is then an error, not a
    # new partition); () = any name
    cultivars: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _within("ingest.pair_tolerance_ms", self.pair_tolerance_ms, 0.0, 1000.0)
        _positive("ingest.max_image_pixels", self.max_image_pixels)
        object.__setattr__(self, "cultivars", tuple(str(c) for c in self.cultivars))

    @property
    def pair_tolerance_ns(self) -> int:
        return round(self.pair_tolerance_ms * 1e6)


@dataclass(frozen=True)
class AnnotationConfig:
    """How an annotator's mask is drawn from the part labels (simulator) or polygons (import)."""

    # unlabelled ring around every peduncle: 1 px, the uncertainty of a tight hand-drawn polygon
    # at its rasterised edge; a wider ring hides the halo a coarse detector paints around the
    # stalk (docs/evaluation.md, "Label margin", measures 0, 1 and 3)
    peduncle_margin_px: int = 1
    # at most 50 px: the ring is a dilation by a (2m+1)^2 ellipse, so 3000 px ran for minutes on
    # a 1280x720 image and 100000 px asked OpenCV for 40 GB; 50 px (0.1 s a 1280x720 image) is
    # far past a hand-drawn outline's uncertainty
    MAX_PEDUNCLE_MARGIN_PX = 50

    def __post_init__(self) -> None:
        _within(
            "annotation.peduncle_margin_px", self.peduncle_margin_px, 0, self.MAX_PEDUNCLE_MARGIN_PX
        )


@dataclass(frozen=True)
class PepperConfig:
    """HSV naive Bayes pepper detector and pepper instances."""

    hue_bins: int = 64
    saturation_bins: int = 32
    value_bins: int = 32
    smoothing: float = 1.0  # Laplace pseudo-count per histogram bin
    train_pixels: int = 400_000  # class-balanced sample of labelled pixels used to fit
    min_area_px: int = 400  # smaller components are not peppers worth a RoI
    open_px: int = 3  # morphological clean-up of the pixel mask
    close_px: int = 7
    merge_gap_px: int = 20  # 3D support: components this close in the image ...
    merge_max_depth_gap_m: float = 0.03  # ... and at the same depth are one fruit (0 px: off)
    min_points: int = 30  # 3D support: fewer valid-depth points give no 3D box
    max_depth_spread_m: float = (
        0.10  # pepper points farther than this from the median depth are other surfaces
    )

    def __post_init__(self) -> None:
        for f in ("hue_bins", "saturation_bins", "value_bins"):
            if not 2 <= getattr(self, f) <= 256:
                raise ValueError(f"pepper.{f} must be in 2..256")
        for f in ("smoothing", "train_pixels", "max_depth_spread_m"):
            _positive(f"pepper.{f}", getattr(self, f))
        if (
            min(self.min_area_px, self.open_px, self.close_px, self.min_points, self.merge_gap_px)
            < 0
        ):
            raise ValueError("pepper: pixel counts must be >= 0")


@dataclass(frozen=True)
class FeatureConfig:
    """Per-point features for PFH-SVM: HSV + 33-bin FPFH over the scene's points around the RoI."""

    normal_radius_m: float = 0.010
    normal_max_nn: int = 30
    fpfh_radius_m: float = 0.025
    fpfh_max_nn: int = 100

    def __post_init__(self) -> None:
        for f in ("normal_radius_m", "normal_max_nn", "fpfh_radius_m", "fpfh_max_nn"):
            _positive(f"features.{f}", getattr(self, f))


@dataclass(frozen=True)
class SplitConfig:
    """Train / validation / test split by recording (frames of one recording are correlated)."""

    seed: int = 0
    validation_fraction: float = 0.15
    test_fraction: float = 0.15

    def __post_init__(self) -> None:
        if not (0 <= self.validation_fraction < 1 and 0 <= self.test_fraction < 1):
            raise ValueError("split fractions must be in [0, 1)")
        if self.validation_fraction + self.test_fraction >= 1:
            raise ValueError("split: validation + test fractions must leave some training data")


RESIZE_MODES = ("fit", "stretch")


@dataclass(frozen=True)
class MiniInceptionConfig:
    """Training and scoring of the MiniInception CNN (peduncle.models).

    ``resize`` says how a RoI crop becomes the network's working image: "fit" (the default)
    keeps its aspect and its own pixels, shrinking only a crop whose longer side exceeds
    ``working_size`` (the cost per RoI then follows its size, and nothing is invented by
    upsampling); "stretch" resizes every crop to ``working_size`` x ``working_size`` (models
    trained before "fit" existed). Training and scoring always use the model's own rule. The
    output stride (8) and the receptive field (102 px) are fixed by the architecture.
    """

    working_size: int = 128
    resize: str = "fit"
    epochs: int = 20
    batch_size: int = 8
    lr: float = 1e-3
    weight_decay: float = 1e-4
    # class weights of the pixel loss: "balanced" = inverse pixel frequency of the training set
    # (capped at max_class_weight), "sqrt" = its square root (the default: validation F1 0.45
    # against 0.39 for "balanced" on a full-sized trip), "none" = plain cross entropy
    class_weighting: str = "sqrt"
    max_class_weight: float = 50.0
    include_non_target: bool = True  # also learn from the other RoIs' labelled pixels
    flip_prob: float = 0.5  # horizontal flips only: the peduncle is above the fruit
    brightness: float = 0.25  # multiplicative, U(1 - b, 1 + b)
    contrast: float = 0.2
    saturation: float = 0.2
    hue_shift: float = 0.02  # fraction of the hue circle
    rotation_deg: float = 10.0
    scale: float = 0.1  # zoom U(1 - s, 1 + s) about the crop centre
    threads: int = 2  # torch threads (1 when the cores are shared with other work)
    # train in bfloat16 mixed precision; scoring stays fp32. None (the default): where the CPU
    # computes bf16 natively (AMX or AVX512-BF16: about 2.5x faster than fp32), fp32 elsewhere
    # (oneDNN emulates bf16 there: 2.4x slower than fp32 on an AVX-512 Ice Lake); true / false
    # force it
    bf16: bool | None = None
    # score in bfloat16 autocast. None (the default): where the CPU computes bf16 natively and
    # the trained model's bf16 scores stayed within 0.02 of fp32 on its validation crops
    # (checked at training, in the manifest's "scoring"); fp32 elsewhere. true / false force it
    score_bf16: bool | None = None
    score_batch: int = 4  # crops of one canvas size per forward pass when scoring
    patch_batch: int = 64  # patches per forward pass in the patch-by-patch baseline

    def __post_init__(self) -> None:
        if not 16 <= self.working_size <= 1024:
            raise ValueError("miniinception.working_size must be in 16..1024")
        if self.resize not in RESIZE_MODES:
            raise ValueError(f"miniinception.resize must be one of {RESIZE_MODES}")
        for f in ("epochs", "batch_size", "lr", "max_class_weight", "threads"):
            _positive(f"miniinception.{f}", getattr(self, f))
        for f in ("score_batch", "patch_batch"):
            _positive(f"miniinception.{f}", getattr(self, f))
        if self.weight_decay < 0:
            raise ValueError("miniinception.weight_decay must be >= 0")
        for f in ("bf16", "score_bf16"):
            if not (getattr(self, f) is None or isinstance(getattr(self, f), bool)):
                raise ValueError(f"miniinception.{f} must be true, false or left unset (auto)")
        if self.class_weighting not in ("balanced", "sqrt", "none"):
            raise ValueError("miniinception.class_weighting must be 'balanced', 'sqrt' or 'none'")
        if not 0 <= self.flip_prob <= 1:
            raise ValueError("miniinception.flip_prob must be in [0, 1]")
        for f in ("brightness", "contrast", "saturation", "hue_shift", "scale"):
            if not 0 <= getattr(self, f) < 1:
                raise ValueError(f"miniinception.{f} must be in [0, 1)")
        if not 0 <= self.rotation_deg <= 45:
            raise ValueError("miniinception.rotation_deg must be in [0, 45]")


@dataclass(frozen=True)
class SvmConfig:
    """PFH-SVM: RBF SVC on the 36 standardised per-point features (HSV + FPFH).

    C and gamma are picked by a ``cv_folds``-fold cross-validated grid search (scored by average
    precision) on a class-balanced sample of ``cv_sample_per_class`` training points per class;
    the final SVC is fitted on a larger balanced sample of ``sample_per_class`` per class.
    """

    c_grid: tuple[float, ...] = (1.0, 10.0, 100.0)
    gamma_grid: tuple[float, ...] = (0.01, 0.03, 0.1)
    cv_folds: int = 3
    cv_sample_per_class: int = 1000
    sample_per_class: int = 3000
    score_batch: int = 8192  # points per block of the fast decision function
    threads: int = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "c_grid", tuple(float(v) for v in self.c_grid))
        object.__setattr__(self, "gamma_grid", tuple(float(v) for v in self.gamma_grid))
        if not self.c_grid or not self.gamma_grid:
            raise ValueError("svm: c_grid and gamma_grid must not be empty")
        for v in (*self.c_grid, *self.gamma_grid):
            _positive("svm grid value", v)
        if self.cv_folds < 2:
            raise ValueError("svm.cv_folds must be >= 2")
        for f in ("cv_sample_per_class", "sample_per_class", "score_batch", "threads"):
            _positive(f"svm.{f}", getattr(self, f))
        if self.cv_sample_per_class < self.cv_folds:
            raise ValueError("svm.cv_sample_per_class must be >= svm.cv_folds")


@dataclass(frozen=True)
class ColourConfig:
    """The colour-only baseline detector: the pepper detector's HSV naive Bayes, fitted on the
    peduncle labels (positive against the labelled negative region)."""

    hue_bins: int = 64
    saturation_bins: int = 32
    value_bins: int = 32
    smoothing: float = 1.0  # Laplace pseudo-count per histogram bin
    train_pixels: int = 2_000_000  # seeded sample of the labelled training pixels

    def __post_init__(self) -> None:
        for f in ("hue_bins", "saturation_bins", "value_bins"):
            if not 2 <= getattr(self, f) <= 256:
                raise ValueError(f"colour.{f} must be in 2..256")
        for f in ("smoothing", "train_pixels"):
            _positive(f"colour.{f}", getattr(self, f))


@dataclass(frozen=True)
class EvaluationConfig:
    """Scoring detections against labels and the simulator's truth."""

    split: str = "test"  # the split the headline figures are computed on
    blade_width_m: float = 0.020  # the cutting blade: a segment this long across the axis
    end_margin: float = 0.05  # a cut within this fraction of either end of the peduncle fails
    # the blade is pushed this far along the approach direction through the cut (about two
    # peduncle diameters); the cut point may lie ahead of the pose by up to this much ...
    blade_travel_m: float = 0.010
    # ... and behind it (the blade starting past the centreline) by this many peduncle radii
    cut_behind_tolerance: float = 0.5
    # a cut needs a real angle between peduncle and blade (along it, the blade cuts nothing)
    min_cut_angle_deg: float = 45.0
    # a pepper detection finds a visible true fruit when their boxes overlap this much (IoU)
    fruit_match_iou: float = 0.5
    examples: int = 4  # example frames drawn in a report
    bootstrap_samples: int = 2000  # resamples of the frames for the 95% intervals
    seed: int = 0  # of the resamples

    def __post_init__(self) -> None:
        if self.split not in ("train", "validation", "test", "all"):
            raise ValueError("evaluation.split must be train, validation, test or all")
        _positive("evaluation.blade_width_m", self.blade_width_m)
        if not 0.0 <= self.end_margin < 0.5:
            raise ValueError("evaluation.end_margin must be in [0, 0.5)")
        if not 0.0 <= self.min_cut_angle_deg <= 90.0:
            raise ValueError("evaluation.min_cut_angle_deg must be in [0, 90]")
        if self.blade_travel_m < 0 or self.cut_behind_tolerance < 0:
            raise ValueError("evaluation.blade_travel_m and cut_behind_tolerance must be >= 0")
        if not 0.0 < self.fruit_match_iou <= 1.0:
            raise ValueError("evaluation.fruit_match_iou must be in (0, 1]")
        if self.examples < 0:
            raise ValueError("evaluation.examples must be >= 0")
        if self.bootstrap_samples < 100:
            raise ValueError("evaluation.bootstrap_samples must be >= 100")


@dataclass(frozen=True)
class PipelineConfig:
    camera: CameraConfig = field(default_factory=CameraConfig)
    roi: RoiConfig = field(default_factory=RoiConfig)
    peduncle_box: PeduncleBoxConfig = field(default_factory=PeduncleBoxConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)
    ingest: IngestConfig = field(default_factory=IngestConfig)
    annotation: AnnotationConfig = field(default_factory=AnnotationConfig)
    pepper: PepperConfig = field(default_factory=PepperConfig)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    miniinception: MiniInceptionConfig = field(default_factory=MiniInceptionConfig)
    svm: SvmConfig = field(default_factory=SvmConfig)
    colour: ColourConfig = field(default_factory=ColourConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PipelineConfig:
        """A config from nested {section: {field: value}}: unknown sections and fields are
        errors, values are coerced to their field's type (a TOML or JSON number, "0.5", a list
        for a tuple) and checked, and every problem is named in one line each (ValueError)."""
        import pydantic

        known = {f.name: f for f in fields(cls)}
        for section, values in data.items():
            if section not in known:
                raise ValueError(f"unknown config section {section!r} (known: {sorted(known)})")
            if not isinstance(values, dict):
                raise ValueError(f"config section [{section}] must be a table of fields")
            types = {f.name: str(f.type) for f in fields(type(getattr(cls(), section)))}
            unknown = set(values) - set(types)
            if unknown:
                raise ValueError(f"unknown field(s) in [{section}]: {sorted(unknown)}")
            for name, value in values.items():  # pydantic's lax mode takes true for 1
                if isinstance(value, bool) and types[name] in ("int", "float"):
                    raise ValueError(
                        f"config {section}.{name}: a number, not a boolean (got {value!r})"
                    )
        try:
            return _adapter().validate_python(data)
        except pydantic.ValidationError as exc:
            raise ValueError(_describe(exc)) from None

    @classmethod
    def load(
        cls, path: str | Path | None = None, overrides: list[str] | None = None
    ) -> PipelineConfig:
        """The defaults, then `path`'s TOML, then ``PEDUNCLE_<SECTION>__<FIELD>`` environment
        variables, then `overrides` (``section.field=value``, the command line's ``--set``)."""
        data: dict[str, dict[str, Any]] = {}
        if path is not None:
            special = Path(path).exists() and not (Path(path).is_file() or Path(path).is_dir())
            if special:  # a FIFO or a device: reading it would block or never end
                raise ValueError(f"config {path}: not a regular file")
            try:
                with open(path, "rb") as fh:
                    data = tomllib.load(fh)
            except OSError as exc:
                raise ValueError(f"config {path}: {exc.strerror or exc}") from None
            except tomllib.TOMLDecodeError as exc:
                raise ValueError(f"config {path}: not valid TOML ({exc})") from None
            loose = [k for k, v in data.items() if not isinstance(v, dict)]
            if loose:  # once Python's "dictionary update sequence element #0 ..."
                raise ValueError(
                    f"config {path}: {', '.join(map(repr, loose))} not in a [section] (a field "
                    "goes under its section's header, e.g. [evaluation] then split = ...)"
                )
        env_names = sorted(k for k in os.environ if k.startswith(ENV_PREFIX) and "__" in k)
        for k in os.environ:  # PEDUNCLE_FILTER_THRESHOLD: meant as a field, silently ignored
            section, _, name = k[len(ENV_PREFIX) :].lower().partition("_")
            if k.startswith(ENV_PREFIX) and "__" not in k and _is_field(section, name):
                raise ValueError(
                    f"environment variable {k}: a config field is set by "
                    f"{ENV_PREFIX}{section.upper()}__{name.upper()} (two underscores)"
                )
        env = [
            f"{k[len(ENV_PREFIX) :].lower().replace('__', '.', 1)}={os.environ[k]}"
            for k in env_names
        ]

        def merged(items: list[str]) -> dict[str, dict[str, Any]]:
            out = {section: dict(values) for section, values in data.items()}
            for item in items:
                key, sep, raw = item.partition("=")
                section, dot, name = key.strip().partition(".")
                if not sep or not dot:
                    raise ValueError(f"override {item!r} must look like section.field=value")
                value = _parse_value(raw.strip())
                if isinstance(value, str) and _is_tuple_field(section, name):
                    value = [v.strip() for v in value.split(",") if v.strip()]  # a,b -> [a, b]
                out.setdefault(section, {})[name] = value
            return out

        try:
            return cls.from_dict(merged([*env, *(overrides or [])]))
        except ValueError as exc:
            if env and _valid(cls, merged(list(overrides or []))):  # the environment's fault
                raise ValueError(f"{exc} (from the environment: {', '.join(env_names)})") from None
            raise

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# pydantic (the validation here, and Prefect's of a flow's typed `config` parameter) refuses
# unknown fields instead of dropping them (a misspelt field is an error wherever it comes from),
# and NaN or infinity for any number
for _section in (PipelineConfig, *(f.default_factory for f in fields(PipelineConfig))):
    _section.__pydantic_config__ = {"extra": "forbid", "allow_inf_nan": False}


@functools.cache
def _adapter():  # noqa: ANN202 - a pydantic TypeAdapter; built once (about 50 ms)
    import pydantic

    return pydantic.TypeAdapter(PipelineConfig)


def config_json_schema() -> dict[str, Any]:
    """The JSON schema of a config (every section and field with its type and default)."""
    return _adapter().json_schema()


def _describe(exc: Any) -> str:
    """A pydantic ValidationError as one line per problem, each naming its field's path."""
    lines = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        got = "" if err["type"] == "value_error" else f" (got {err.get('input')!r})"
        lines.append(f"config {where}: {msg}{got}")
    return "; ".join(lines)


def _is_field(section: str, name: str) -> bool:
    block = {f.name: f for f in fields(PipelineConfig)}.get(section)
    return block is not None and name in {f.name for f in fields(block.default_factory())}


def _is_tuple_field(section: str, name: str) -> bool:
    block = {f.name: f for f in fields(PipelineConfig)}.get(section)
    if block is None:
        return False
    types = {f.name: str(f.type) for f in fields(block.default_factory())}
    return types.get(name, "").startswith("tuple")


def _valid(cls: type, data: dict[str, dict[str, Any]]) -> bool:
    try:
        cls.from_dict(data)
    except ValueError:
        return False
    return True


def _parse_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw  # a bare string


def storage_root(explicit: str | None = None) -> str:
    """--storage, else $PEDUNCLE_STORAGE, else storage/."""
    return explicit or os.environ.get(STORAGE_ENV) or DEFAULT_STORAGE
