"""MiniInception training engine: data preparation, seeded augmentation, the ignore-index loss,
one training epoch, validation (pixel PR and F1), best-checkpointing, and dense scoring (the
patch-by-patch baseline is `peduncle.models.patches`).

Coordinates. A RoI colour crop (h x w) becomes the working image (h' x w', `working_shape`: by
default the crop itself, shrunk only when its longer side exceeds the working size) and is
normalised; the network sees it zero-padded (the RoI-masked image: outside the RoI is nothing).
Output cell (i, j) of the dense pass scores working pixel (8i + 4, 8j + 4); scores in between are
linearly interpolated from the grid (exact at the grid pixels), then the map is resized back to
the crop's h x w when the working image was resized.

Batches. Images of different sizes share a forward pass on a zero canvas (each at its top left,
the canvas's sides rounded up to a multiple of the output stride): as every convolution is valid
and the outside of a RoI is zeros anyway, each image's cells get exactly the logits the image
alone gets, so training (canvases of mixed sizes) and scoring (one image, or a batch of one
canvas size) see the same function.
"""

from __future__ import annotations

import copy
import functools
import itertools
import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from ..config import MiniInceptionConfig
from ..metrics import NEGATIVE, POSITIVE, pr_summary
from .miniinception import GEOMETRY, STAGES, MiniInception, fold_batchnorm, forward_zero_padded

IGNORE = 255  # target value of unlabelled pixels (the loss's ignore_index)
MEAN, STD = 0.5, 0.25  # input normalisation: (rgb / 255 - MEAN) / STD; padding is 0 = mid-grey


# ------------------------------------------------------------------------------------ threads


@contextmanager
def torch_threads(n: int, deterministic: bool = True) -> Iterator[None]:
    """Run with `n` torch threads and (when asked) deterministic algorithms; restore after."""
    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(max(1, n))
    if deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.set_num_threads(old_threads)
        torch.use_deterministic_algorithms(old_det)


@functools.cache
def native_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (AMX or AVX512-BF16). Elsewhere oneDNN
    emulates it, slower than fp32 (2.4x per training step on an AVX-512 Ice Lake)."""
    try:
        with open("/proc/cpuinfo") as fh:
            flags = next(
                (line.split(":", 1)[1].split() for line in fh if line.startswith("flags")), []
            )
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def train_in_bf16(cfg: MiniInceptionConfig) -> bool:
    """The training precision: cfg.bf16 when set, else bf16 exactly where it is native."""
    return native_bf16() if cfg.bf16 is None else cfg.bf16


# A faster scoring mode must keep the scores within one step of the 50-threshold grid (1/49):
# then no threshold's decisions move by more than one grid step
SCORE_TOLERANCE = 0.02


def score_in_bf16(cfg: MiniInceptionConfig, check: dict | None) -> bool:
    """The scoring precision: cfg.score_bf16 when set, else bf16 where it is native and the
    model's `bf16_check` stayed within SCORE_TOLERANCE."""
    if cfg.score_bf16 is not None:
        return cfg.score_bf16
    return native_bf16() and bool((check or {}).get("within_tolerance"))


def bf16_check(model: MiniInception, crops: Sequence[np.ndarray], cfg: MiniInceptionConfig) -> dict:
    """How far bf16 scores are from fp32 on `crops` (a trained model's validation crops)."""
    ref = score_crops(model, crops, cfg)
    low = score_crops(model, crops, cfg, bf16=True)
    d = max(
        (float(np.abs(a - b).max()) for a, b in zip(ref, low, strict=True) if a.size), default=0.0
    )
    return {
        "max_score_difference": d,
        "tolerance": SCORE_TOLERANCE,
        "within_tolerance": d <= SCORE_TOLERANCE,
        "crops": len(crops),
    }


# ------------------------------------------------------------------------------------ samples


@dataclass
class Sample:
    """One RoI at working size: RGB uint8 (S, S, 3) and target uint8 (S, S): 1 peduncle,
    0 not, IGNORE unlabelled. `labels` keeps the crop-size annotation (0/1/2) for evaluation."""

    image: np.ndarray
    target: np.ndarray
    labels: np.ndarray | None = None
    crop: np.ndarray | None = None  # the crop-size RGB (kept for validation scoring)
    key: tuple = ()
    # how much the sample's labelled pixels count in the training loss (its trip's weight,
    # `--trip-weight`): 1 is the plain loss, 0 leaves the sample out (`weighted_loss_fn`)
    weight: float = 1.0


def working_shape(h: int, w: int, cfg: MiniInceptionConfig) -> tuple[int, int]:
    """(height, width) of the working image of an h x w crop under the model's resize rule:
    "fit" keeps the crop's aspect and only ever shrinks it (longer side at most working_size),
    "stretch" is working_size square."""
    size = cfg.working_size
    if cfg.resize == "stretch":
        return size, size
    scale = min(1.0, size / max(h, w))
    return max(1, round(h * scale)), max(1, round(w * scale))


def to_working(rgb: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = rgb.shape[:2]
    if (h, w) == tuple(shape):
        return rgb
    interp = cv2.INTER_AREA if h * w > shape[0] * shape[1] else cv2.INTER_LINEAR
    return cv2.resize(rgb, (shape[1], shape[0]), interpolation=interp)


def target_from_labels(labels: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """0/1/2 annotation (any size) -> working-shape target 1/0/IGNORE (nearest neighbour)."""
    lab = labels
    if labels.shape != tuple(shape):
        lab = cv2.resize(labels, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
    out = np.full(lab.shape, IGNORE, np.uint8)
    out[lab == POSITIVE] = 1
    out[lab == NEGATIVE] = 0
    return out


def make_sample(
    rgb: np.ndarray,
    labels: np.ndarray,
    cfg: MiniInceptionConfig,
    keep_crop: bool = False,
    key: tuple = (),
) -> Sample:
    shape = working_shape(*rgb.shape[:2], cfg)
    return Sample(
        to_working(rgb, shape),
        target_from_labels(labels, shape),
        labels if keep_crop else None,
        rgb if keep_crop else None,
        key,
    )


def class_weights(samples: Sequence[Sample], cfg: MiniInceptionConfig) -> torch.Tensor:
    """Loss weights of (not peduncle, peduncle): inverse pixel frequency ("balanced") or its
    square root ("sqrt"), capped at max_class_weight; or none. A sample's pixels are counted
    `sample.weight` times, as the loss counts them."""
    if cfg.class_weighting == "none":
        return torch.ones(2)
    counts = np.zeros(2)
    for s in samples:
        counts += s.weight * np.bincount(s.target[s.target != IGNORE], minlength=2)[:2]
    counts = np.maximum(counts, 1)
    w = counts.sum() / (2 * counts)
    if cfg.class_weighting == "sqrt":
        w = np.sqrt(w)
    w = np.minimum(w, cfg.max_class_weight)
    return torch.tensor(w, dtype=torch.float32)


# ------------------------------------------------------------------------------------ augmentation


def augment(
    image: np.ndarray, target: np.ndarray, cfg: MiniInceptionConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """One seeded random view: the same flip / rotation / zoom on image and target (target
    resampled by nearest neighbour, outside the crop = IGNORE), then colour jitter."""
    h, w = image.shape[:2]
    flip = rng.random() < cfg.flip_prob
    angle = rng.uniform(-cfg.rotation_deg, cfg.rotation_deg)
    zoom = rng.uniform(1 - cfg.scale, 1 + cfg.scale)
    bright = rng.uniform(1 - cfg.brightness, 1 + cfg.brightness)
    contrast = rng.uniform(1 - cfg.contrast, 1 + cfg.contrast)
    sat = rng.uniform(1 - cfg.saturation, 1 + cfg.saturation)
    hue = rng.uniform(-cfg.hue_shift, cfg.hue_shift) * 360.0
    m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle, zoom)
    if flip:  # x -> w - 1 - x after the rotation
        m = np.array([[-1, 0, w - 1], [0, 1, 0]], np.float64) @ np.vstack([m, [0, 0, 1]])
    img = cv2.warpAffine(
        image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101
    )
    tgt = cv2.warpAffine(
        target,
        m,
        (w, h),
        flags=cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=IGNORE,
    )
    f = img.astype(np.float32) / 255.0
    if hue or sat != 1:
        hsv = cv2.cvtColor(f, cv2.COLOR_RGB2HSV)  # H in degrees, S and V in 0..1
        hsv[..., 0] = np.mod(hsv[..., 0] + hue, 360.0)
        hsv[..., 1] = np.clip(hsv[..., 1] * sat, 0, 1)
        f = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    f = (f - f.mean()) * contrast + f.mean()
    f = np.clip(f * bright, 0, 1)
    return (f * 255.0 + 0.5).astype(np.uint8), tgt


# ------------------------------------------------------------------------------------ tensors


def normalise(images: np.ndarray) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float32 normalised."""
    x = torch.from_numpy(np.ascontiguousarray(images)).float().div_(255.0)
    return x.sub_(MEAN).div_(STD).permute(0, 3, 1, 2)


# Scoring canvases' sides are rounded up to this many pixels (a multiple of the stride, so grids
# stay aligned): fewer distinct input sizes, so oneDNN's primitive cache (1,024 kernels by
# default) keeps its kernels instead of generating them again for every RoI size. On a simulated
# trip's RoIs: 0.42 M RoI px/s at 8, 0.70 M at 32, 0.60 M at 64 (more zeros computed). Training
# canvases are only rounded to the stride: the zeros there enter batch norm's statistics.
CANVAS_QUANTUM = 32


def _round_up(n: int, quantum: int) -> int:
    return quantum * -(-n // quantum)


def canvas(images: Sequence[np.ndarray], quantum: int = GEOMETRY.stride) -> torch.Tensor:
    """Normalised (B, 3, H, W) batch of HxWx3 uint8 images of any sizes, each at the top left
    of a zero canvas whose sides are the largest's rounded up to `quantum` (a multiple of the
    stride: every image's grid, and so its scores, stay as the image alone has them)."""
    if quantum % GEOMETRY.stride:
        raise ValueError(f"canvas quantum {quantum} is not a multiple of the stride")
    hs, ws = zip(*(im.shape[:2] for im in images), strict=True)
    out = torch.zeros(len(images), 3, _round_up(max(hs), quantum), _round_up(max(ws), quantum))
    for i, im in enumerate(images):
        out[i, :, : hs[i], : ws[i]] = normalise(im[None])[0]
    return out


def pad_dense(x: torch.Tensor) -> torch.Tensor:
    """Zero-pad a normalised (B, 3, H, W) batch for the dense pass (channels-last memory)."""
    (t, b), (lf, r) = GEOMETRY.padding(x.shape[-2]), GEOMETRY.padding(x.shape[-1])
    return F.pad(x, (lf, r, t, b)).contiguous(memory_format=torch.channels_last)


def interp_matrix(size: int, stride: int = GEOMETRY.stride) -> torch.Tensor:
    """(size, cells) linear interpolation from grid cells (cell i at pixel stride*i + stride//2)
    to pixels; clamped at the ends; rows of grid pixels are exactly one-hot."""
    cells = GEOMETRY.grid(size)
    u = (np.arange(size) - stride // 2) / stride
    i0 = np.clip(np.floor(u).astype(int), 0, cells - 1)
    i1 = np.clip(i0 + 1, 0, cells - 1)
    w1 = np.clip(u - np.floor(u), 0, 1)
    w1[(u < 0) | (i1 == i0)] = 0.0
    m = np.zeros((size, cells), np.float32)
    np.add.at(m, (np.arange(size), i0), 1 - w1)
    np.add.at(m, (np.arange(size), i1), w1)
    return torch.from_numpy(m)


def upsample(grid_logits: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(B, C, gh', gw') grid logits -> (B, C, h, w) per-pixel logits from the grid's first
    cells of an h x w image (a canvas's grid may hold more)."""
    a, b = interp_matrix(h), interp_matrix(w)
    g = grid_logits[..., : a.shape[1], : b.shape[1]]
    return torch.einsum("yi,bcij,xj->bcyx", a, g, b)


def dense_logits(model: MiniInception, x: torch.Tensor) -> torch.Tensor:
    """Per-pixel logits (B, 2, H, W) of a normalised batch: one forward pass per crop."""
    return upsample(model(pad_dense(x)), *x.shape[-2:])


def loss_fn(logits: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted cross entropy over labelled pixels only (IGNORE pixels contribute nothing)."""
    return F.cross_entropy(logits, target.long(), weight=weights, ignore_index=IGNORE)


def weighted_loss_fn(
    logits: torch.Tensor, target: torch.Tensor, weights: torch.Tensor, pixel_weights: torch.Tensor
) -> torch.Tensor:
    """`loss_fn` with each labelled pixel's term also multiplied by `pixel_weights` (its
    sample's weight), over the same denominator as `loss_fn` (the class weights of the labelled
    pixels, without the sample weights): weight 1 everywhere is `loss_fn` (to float rounding),
    a sample of weight W counts W times, and a batch of weight-0 samples contributes nothing
    (a weighted mean per batch instead would make the weights act only within mixed batches)."""
    t = target.long()
    labelled = t != IGNORE
    per_pixel = F.cross_entropy(logits, t, weight=weights, ignore_index=IGNORE, reduction="none")
    denominator = (weights[torch.where(labelled, t, 0)] * labelled).sum()
    return (per_pixel * pixel_weights).sum() / denominator


def score_from_logits(logits: torch.Tensor) -> torch.Tensor:
    """P(peduncle) = softmax's class-1 probability, as sigmoid of the logit difference."""
    return torch.sigmoid(logits[:, 1] - logits[:, 0])


# ------------------------------------------------------------------------------------ scoring


def to_crop_size(score: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = shape
    if score.shape == (h, w):
        return score.astype(np.float32, copy=False)
    return cv2.resize(score.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)


@torch.no_grad()
def score_crops(
    model: MiniInception,
    crops: Sequence[np.ndarray],
    cfg: MiniInceptionConfig,
    bf16: bool = False,
) -> list[np.ndarray]:
    """Dense mode: P(peduncle) per pixel (float32, crop size) of each RGB crop, by the
    padding-skipping forward pass. Crops whose working images round up to one canvas size
    share passes (`score_batch` at a time); `bf16` runs the network in bfloat16 autocast
    (detection decides with `score_in_bf16`)."""
    net = fold_batchnorm(model)
    shapes = [working_shape(*c.shape[:2], cfg) for c in crops]

    def padded(i: int) -> tuple[int, int]:
        return tuple(_round_up(n, CANVAS_QUANTUM) for n in shapes[i])

    out: list[np.ndarray] = [np.zeros(0, np.float32)] * len(crops)
    for _, same in itertools.groupby(sorted(range(len(crops)), key=padded), key=padded):
        same = list(same)
        for k in range(0, len(same), cfg.score_batch):
            idx = same[k : k + cfg.score_batch]
            images = [to_working(crops[i], shapes[i]) for i in idx]
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                grid = forward_zero_padded(net, canvas(images, CANVAS_QUANTUM)).float()
            for b, i in enumerate(idx):
                logits = upsample(grid[b : b + 1], *shapes[i])
                out[i] = to_crop_size(score_from_logits(logits)[0].numpy(), crops[i].shape[:2])
    return out


# ------------------------------------------------------------------------------------ metrics


# ------------------------------------------------------------------------------------ training


@dataclass
class EpochLog:
    epoch: int
    train_loss: float
    seconds: float
    validation: dict = field(default_factory=dict)
    best: bool = False


@dataclass
class FitResult:
    model: MiniInception
    best_epoch: int
    validation: dict
    history: list[EpochLog]
    step_losses: list[float]
    class_weights: list[float]
    seconds: float
    precision: str = "fp32"  # of the training steps: "bf16" or "fp32"
    frozen: tuple[str, ...] = ()  # the stages kept as they started (`freeze`)
    lr: float = 0.0  # the one-cycle schedule's peak learning rate


def check_freeze(n: int) -> None:
    """ValueError unless `freeze(model, n)` can freeze that many stages (0..8)."""
    if not 0 <= n < len(STAGES):
        raise ValueError(
            f"freeze {n}: MiniInception has {len(STAGES) - 1} stages before its fully connected "
            f"layer ({', '.join(STAGES[:-1])}); freeze 0..{len(STAGES) - 1}"
        )


def freeze(model: MiniInception, n: int) -> tuple[str, ...]:
    """Freeze the first `n` of the network's stages (`STAGES`; fc is never frozen): their
    parameters stop taking gradients; `train_mode` keeps their batch norms in eval mode. The
    frozen stages' names."""
    check_freeze(n)
    frozen = STAGES[:n]
    for name in frozen:
        getattr(model, name).requires_grad_(False)
    return frozen


def train_mode(model: MiniInception, frozen: Sequence[str] = ()) -> None:
    """Training mode, except the `frozen` stages: in eval mode their batch norms normalise with
    the running statistics they started with and do not update them, so a frozen stage stays
    exactly the function (and the state) it was."""
    model.train()
    for name in frozen:
        getattr(model, name).eval()


def train_epoch(
    model: MiniInception,
    optimiser: torch.optim.Optimizer,
    samples: Sequence[Sample],
    weights: torch.Tensor,
    cfg: MiniInceptionConfig,
    rng: np.random.Generator,
    scheduler: torch.optim.lr_scheduler.LRScheduler | None = None,
    on_step: Callable[[float], None] | None = None,
    augmentation: bool = True,
    frozen: Sequence[str] = (),
) -> list[float]:
    """One pass over `samples` in a seeded order, seeded augmentation; the step losses.
    Samples' weights other than 1 weight the loss (`weighted_loss_fn`); `frozen` stages stay
    in eval mode (`train_mode`)."""
    train_mode(model, frozen)
    bf16 = train_in_bf16(cfg)
    weighted = any(s.weight != 1.0 for s in samples)
    order = rng.permutation(len(samples))
    losses = []
    for i in range(0, len(order), cfg.batch_size):
        idx = order[i : i + cfg.batch_size]
        pairs = [
            augment(samples[j].image, samples[j].target, cfg, rng)
            if augmentation
            else (samples[j].image, samples[j].target)
            for j in idx
        ]
        if all(bool((t == IGNORE).all()) for _, t in pairs):
            continue  # nothing labelled in this batch (all flipped/zoomed away)
        if weighted and not any(samples[j].weight for j in idx):
            continue  # only weight-0 samples: nothing to learn from (the draws are made)
        # mixed precision: the convolutions in bfloat16 where native, the loss in float32;
        # scoring (validation, detection) stays float32
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            grid = model(pad_dense(canvas([p[0] for p in pairs]))).float()
        # each image's own pixels, interpolated from its own cells as scoring does
        logits = torch.cat(
            [upsample(grid[b : b + 1], *t.shape).flatten(2) for b, (_, t) in enumerate(pairs)], 2
        )
        target = torch.from_numpy(np.concatenate([t.ravel() for _, t in pairs]))[None]
        if weighted:
            pixel_weights = torch.from_numpy(
                np.concatenate(
                    [
                        np.full(t.size, samples[j].weight, np.float32)
                        for j, (_, t) in zip(idx, pairs, strict=True)
                    ]
                )
            )[None]
            loss = weighted_loss_fn(logits, target, weights, pixel_weights)
        else:  # the plain loss, bit for bit as before weights existed
            loss = loss_fn(logits, target, weights)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        if scheduler is not None:
            scheduler.step()
        losses.append(float(loss.detach()))
        if on_step:
            on_step(losses[-1])
    return losses


def evaluate(model: MiniInception, samples: Sequence[Sample], cfg: MiniInceptionConfig) -> dict:
    """Pixel PR on the validation crops at their own resolution (labelled pixels only)."""
    if not samples:
        return pr_summary(np.zeros(0), np.zeros(0))
    scores = score_crops(model, [s.crop for s in samples], cfg)
    return pr_summary(
        np.concatenate([s.ravel() for s in scores]),
        np.concatenate([s.labels.ravel() for s in samples]),
    )


def new_model(seed: int, init_state: dict[str, torch.Tensor] | None = None) -> MiniInception:
    """A seeded random MiniInception, or one holding `init_state` (a trained model's
    `state_dict`: fine-tuning starts from it)."""
    torch.manual_seed(seed)
    model = MiniInception().to(memory_format=torch.channels_last)
    if init_state is not None:
        model.load_state_dict(init_state)
    return model


def fit(
    train: Sequence[Sample],
    validation: Sequence[Sample],
    cfg: MiniInceptionConfig,
    seed: int = 0,
    epochs: int | None = None,
    checkpoint_dir: Path | None = None,
    on_step: Callable[[int, float], None] | None = None,
    on_epoch: Callable[[EpochLog], None] | None = None,
    *,
    init_state: dict[str, torch.Tensor] | None = None,
    freeze_stages: int = 0,
    lr_scale: float = 1.0,
) -> FitResult:
    """Train for `epochs` (default cfg.epochs); keep (and checkpoint) the epoch with the best
    validation F1 (without validation data: the last epoch).

    Fine-tuning: start from `init_state` (a trained model's weights) instead of seeded random
    ones, keep its first `freeze_stages` stages as they are (`freeze`), and scale the learning
    rate by `lr_scale` (the one-cycle schedule's peak is cfg.lr * lr_scale)."""
    if not train:
        raise ValueError("no training samples")
    if not any(s.weight for s in train):
        raise ValueError("every training sample has weight 0")
    if not (math.isfinite(lr_scale) and lr_scale > 0):
        raise ValueError(f"lr_scale must be > 0, got {lr_scale}")
    epochs = epochs or cfg.epochs
    start = time.perf_counter()
    with torch_threads(cfg.threads):
        model = new_model(seed, init_state)
        frozen = freeze(model, freeze_stages)
        weights = class_weights(train, cfg)
        lr = cfg.lr * lr_scale
        trainable = [p for p in model.parameters() if p.requires_grad]
        optimiser = torch.optim.AdamW(trainable, lr=lr, weight_decay=cfg.weight_decay)
        steps = epochs * math.ceil(len(train) / cfg.batch_size)
        scheduler = torch.optim.lr_scheduler.OneCycleLR(
            optimiser, max_lr=lr, total_steps=steps, pct_start=0.15
        )
        history, step_losses = [], []
        best_state, best_epoch, best_val = None, -1, None
        for epoch in range(epochs):
            t0 = time.perf_counter()
            rng = np.random.default_rng([seed, epoch])
            losses = train_epoch(
                model,
                optimiser,
                train,
                weights,
                cfg,
                rng,
                scheduler,
                on_step=(lambda v, e=epoch: on_step(e, v)) if on_step else None,
                frozen=frozen,
            )
            step_losses += losses
            val = evaluate(model, validation, cfg) if validation else {}
            better = best_val is None or (val.get("f1", 0.0) >= best_val.get("f1", 0.0))
            log = EpochLog(
                epoch,
                float(np.mean(losses)) if losses else float("nan"),
                time.perf_counter() - t0,
                val,
                better,
            )
            if better:
                best_state = copy.deepcopy(model.state_dict())
                best_epoch, best_val = epoch, val
                if checkpoint_dir is not None:
                    checkpoint_dir.mkdir(parents=True, exist_ok=True)
                    torch.save(best_state, checkpoint_dir / "best.pt")
            history.append(log)
            if on_epoch:
                on_epoch(log)
        model.load_state_dict(best_state)
        model.eval()
    return FitResult(
        model,
        best_epoch,
        best_val or {},
        history,
        step_losses,
        weights.tolist(),
        time.perf_counter() - start,
        "bf16" if train_in_bf16(cfg) else "fp32",
        frozen,
        lr,
    )
