"""MiniInception: a small fully convolutional CNN that scores every pixel of a RoI crop.

Structure (the paper's): 8 convolutional layers, two of which are Inception modules (parallel
1x1 / 3x3 / 5x5 / 3x3-max-pool branches, concatenated), and one fully connected layer. The fully
connected layer is a convolution whose kernel covers the last feature map of one patch, so the
network is *fully convolutional*: one forward pass over a (padded) crop scores a grid of pixels
with the output stride, exactly as the same network applied to each pixel's own patch would.

To make that equality exact, every convolution and pooling is *valid* (no padding inside the
network): a patch's score depends on the patch's pixels only. The Inception branches shrink by
different amounts (0, 2, 4 and 2 pixels), so each is centre-cropped to the 5x5 branch's size before
the concatenation. The crop itself is padded with zeros (the RoI-masked image: outside the RoI is
nothing) by half the receptive field, so that the patches of border pixels exist.
"""

from __future__ import annotations

import copy
import weakref
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

N_CLASSES = 2  # 0: not peduncle, 1: peduncle


def _crop(x: torch.Tensor, by: int) -> torch.Tensor:
    return x[..., by : x.shape[-2] - by, by : x.shape[-1] - by] if by else x


class ConvBNReLU(nn.Sequential):
    def __init__(self, cin: int, cout: int, k: int) -> None:
        super().__init__(nn.Conv2d(cin, cout, k, bias=False), nn.BatchNorm2d(cout), nn.ReLU())


class Inception(nn.Module):
    """GoogLeNet-style module with valid convolutions; branches centre-cropped to one size."""

    def __init__(self, cin: int, b1: int, r3: int, b3: int, r5: int, b5: int, bp: int) -> None:
        super().__init__()
        self.b1 = ConvBNReLU(cin, b1, 1)
        self.b3 = nn.Sequential(ConvBNReLU(cin, r3, 1), ConvBNReLU(r3, b3, 3))
        self.b5 = nn.Sequential(ConvBNReLU(cin, r5, 1), ConvBNReLU(r5, b5, 5))
        self.bp = nn.Sequential(nn.MaxPool2d(3, stride=1), ConvBNReLU(cin, bp, 1))
        self.out_channels = b1 + b3 + b5 + bp

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat(
            [_crop(self.b1(x), 2), _crop(self.b3(x), 1), self.b5(x), _crop(self.bp(x), 1)], 1
        )


@dataclass(frozen=True)
class Geometry:
    """Where a patch sits: receptive field (patch size), output stride, and the padding that
    centres output cell (i, j) on working pixel (stride*i + stride//2, stride*j + stride//2)."""

    receptive_field: int
    stride: int

    @property
    def pad_before(self) -> int:
        # window of cell i starts at padded row stride*i; its pixel is stride*i + stride//2
        return (self.receptive_field - 1) // 2 - self.stride // 2

    def padding(self, size: int) -> tuple[int, int]:
        """(before, after) zero padding of a working image side `size` for a grid of
        ceil(size / stride) cells."""
        cells = -(-size // self.stride)
        total = self.stride * (cells - 1) + self.receptive_field
        return self.pad_before, total - size - self.pad_before

    def grid(self, size: int) -> int:
        return -(-size // self.stride)


class MiniInception(nn.Module):
    """8 conv layers (conv1-3, inception4, inception5, conv6-8) + 1 fully connected layer;
    5,078,386 parameters, receptive field 102 px, output stride 8.

    ===========  =============================================  =========  ======
    layer        what                                           stride in  out ch
    ===========  =============================================  =========  ======
    conv1        3x3 conv, BN, ReLU; 2x2 max-pool                1          48
    conv2        3x3 conv, BN, ReLU; 2x2 max-pool                2          96
    conv3        3x3 conv, BN, ReLU                              4          160
    inception4   1x1 64 | 1x1 96-3x3 128 | 1x1 24-5x5 48 |       4          272
                 pool-1x1 32; then 2x2 max-pool
    inception5   1x1 128 | 1x1 128-3x3 256 | 1x1 32-5x5 96 |     8          512
                 pool-1x1 32
    conv6        3x3 conv, BN, ReLU                              8          792
    conv7        1x1 conv, BN, ReLU                              8          512
    conv8        1x1 conv, BN, ReLU                              8          384
    fc           the fully connected layer over a patch's last   8          2
                 3x3x384 feature map, as a 3x3 convolution
    ===========  =============================================  =========  ======
    """

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = ConvBNReLU(3, 48, 3)
        self.conv2 = ConvBNReLU(48, 96, 3)
        self.conv3 = ConvBNReLU(96, 160, 3)
        self.inception4 = Inception(160, 64, 96, 128, 24, 48, 32)
        self.inception5 = Inception(self.inception4.out_channels, 128, 128, 256, 32, 96, 32)
        self.conv6 = ConvBNReLU(self.inception5.out_channels, 792, 3)
        self.conv7 = ConvBNReLU(792, 512, 1)
        self.conv8 = ConvBNReLU(512, 384, 1)
        self.fc = nn.Conv2d(384, N_CLASSES, 3)  # the fully connected layer, as a convolution
        self.pool = nn.MaxPool2d(2)

    @property
    def geometry(self) -> Geometry:
        return GEOMETRY

    def features(self, x: torch.Tensor) -> torch.Tensor:
        x = self.pool(self.conv1(x))
        x = self.pool(self.conv2(x))
        x = self.conv3(x)
        x = self.pool(self.inception4(x))
        x = self.inception5(x)
        return self.conv8(self.conv7(self.conv6(x)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits (B, 2, gh, gw) of a zero-padded normalised image (B, 3, H, W)."""
        return self.fc(self.features(x))

    def classify_patches(self, patches: torch.Tensor) -> torch.Tensor:
        """The original use: patches (B, 3, R, R) -> logits (B, 2), the fc layer as a matrix
        product over the flattened last feature map."""
        f = self.features(patches).flatten(1)
        return F.linear(f, self.fc.weight.flatten(1), self.fc.bias)


# The network's stages in forward order: the paper's 8 convolutional layers (two of them
# Inception modules), then the fully connected layer. The unit of freezing when fine-tuning
# (`engine.freeze`: the first N stages, so at most the 8 before fc).
STAGES = ("conv1", "conv2", "conv3", "inception4", "inception5", "conv6", "conv7", "conv8", "fc")


def _receptive_field() -> tuple[int, int]:
    """(receptive field, stride) of MiniInception, by walking its layers."""
    r, s = 1, 1
    # (kernel, stride) in order: conv1, pool, conv2, pool, conv3, inception4 (5x5), pool,
    # inception5 (5x5), conv6, conv7, conv8, fc
    for k, st in [(3, 1), (2, 2), (3, 1), (2, 2), (3, 1), (5, 1), (2, 2), (5, 1)]:
        r += (k - 1) * s
        s *= st
    for k in (3, 1, 1, 3):
        r += (k - 1) * s
    return r, s


GEOMETRY = Geometry(*_receptive_field())


def fold_batchnorm(model: MiniInception) -> MiniInception:
    """An inference copy with each eval-mode BatchNorm folded into its convolution's weights and
    bias, and in-place ReLUs: the same function (to float rounding) with fewer passes over
    each feature map, about 1.4x faster on this CPU. A model without batch norm comes back as
    is."""
    if not any(isinstance(m, nn.BatchNorm2d) for m in model.modules()):
        return model.eval()  # already folded
    fused = copy.deepcopy(model).eval()
    with torch.no_grad():
        for block in fused.modules():
            if isinstance(block, ConvBNReLU) and isinstance(block[1], nn.BatchNorm2d):
                conv, bn = block[0], block[1]
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                folded = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size)
                folded.weight.copy_(conv.weight * scale[:, None, None, None])
                folded.bias.copy_(bn.bias - bn.running_mean * scale)
                block[0], block[1], block[2] = folded, nn.Identity(), nn.ReLU(inplace=True)
    return fused.to(memory_format=torch.channels_last)


# ------------------------------------------------------------------------------------ scoring fast


@dataclass(frozen=True)
class _Map:
    """A feature map of extent (h, w) that equals the per-channel constant `k` outside a core
    box at (top, left): `d` holds the core minus `k`, so zero-padding `d` pads with `k`."""

    d: torch.Tensor  # (B, C, core h, core w)
    k: torch.Tensor  # (C,)
    top: int
    left: int
    h: int
    w: int

    def take(self, r0: int, r1: int, c0: int, c1: int) -> torch.Tensor:
        """Deviations from `k` over rows [r0, r1) x cols [c0, c1) (zero outside the core)."""
        hc, wc = self.d.shape[-2:]
        y0, y1 = max(r0, self.top), min(r1, self.top + hc)
        x0, x1 = max(c0, self.left), min(c1, self.left + wc)
        if y0 >= y1 or x0 >= x1:
            return self.d.new_zeros((*self.d.shape[:2], r1 - r0, c1 - c0))
        core = self.d[..., y0 - self.top : y1 - self.top, x0 - self.left : x1 - self.left]
        pad = (x0 - c0, c1 - x1, y0 - r0, r1 - y1)
        return F.pad(core, pad) if any(pad) else core


def _window(start: int, size: int, extent: int, k: int, s: int) -> tuple[int, int, int, int, int]:
    """Output rows [o0, o1) of a valid k-window, stride-s op that touch input rows
    [start, start + size) of an `extent`-row input, the input rows [i0, i1) they read, and the
    output extent."""
    out = (extent - k) // s + 1
    o0 = max(0, -(-(start - k + 1) // s))
    o1 = min(out, (start + size - 1) // s + 1)
    return o0, o1, s * o0, s * (o1 - 1) + k, out


def _sliding(
    m: _Map, k: int, s: int, op: Callable[[torch.Tensor], torch.Tensor]
) -> tuple[torch.Tensor, int, int, int, int]:
    """`op` (a valid k-window, stride-s layer) on the part of `m` that reaches outside its
    constant: the result and the output core's top, left and the output extent."""
    r0, r1, i0, i1, oh = _window(m.top, m.d.shape[-2], m.h, k, s)
    c0, c1, j0, j1, ow = _window(m.left, m.d.shape[-1], m.w, k, s)
    return op(m.take(i0, i1, j0, j1)), r0, c0, oh, ow


# oneDNN's convolution with a weight packed once into its blocked layout and the ReLU fused (what
# torch's inductor emits on CPU); plain F.conv2d re-packs the weight on every call, which costs
# more than the arithmetic for small crops. F.conv2d stays the fallback and serves autocast.
_PACKED_CONV = torch.backends.mkldnn.is_available() and hasattr(
    torch.ops.mkldnn, "_convolution_pointwise"
)
# Only a large weight gains (conv6's 3.6M: 1.3-1.9x): for small ones re-packing is cheap, and a
# weight packed without knowing the input's size can suit oneDNN worse (measured up to 20x
# slower on 9x9 inputs; 1x1 convolutions always slower).
_PACK_FROM = 1_000_000
_prepared: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _prepare(conv: nn.Conv2d, k: torch.Tensor) -> tuple[torch.Tensor, object]:
    """(bias, packed weight or None) of `conv` for an input that is `k` outside its core: the
    bias absorbs the constant, bias + W.k. Cached per layer until its weights or `k` change."""
    cached = _prepared.get(conv)
    if cached is None or cached[0] != conv.weight._version or not torch.equal(cached[1], k):
        bias = conv.bias + conv.weight.sum((2, 3)) @ k
        packed = None
        if _PACKED_CONV and conv.kernel_size[0] > 1 and conv.weight.numel() >= _PACK_FROM:
            packed = torch._C._nn.mkldnn_reorder_conv2d_weight(
                conv.weight.contiguous().to_mkldnn(), [0, 0], [1, 1], [1, 1], 1
            )
        cached = (conv.weight._version, k.clone(), bias, packed)
        _prepared[conv] = cached
    return cached[2], cached[3]


def _conv(m: _Map, conv: nn.Conv2d, relu: bool = True) -> _Map:
    """A valid, stride-1, biased convolution (+ ReLU) computed on the core only: outside it
    the output is the constant W.k + b; inside, conv(d) with that constant as its bias."""
    bias, packed = _prepare(conv, m.k)
    autocast = torch.is_autocast_enabled("cpu")

    def run(t: torch.Tensor) -> torch.Tensor:
        if packed is None or autocast:
            y = F.conv2d(t, conv.weight, bias)
            return y.relu_() if relu else y
        t = t.contiguous(memory_format=torch.channels_last)
        act = "relu" if relu else "none"
        return torch.ops.mkldnn._convolution_pointwise(
            t, packed, bias, [0, 0], [1, 1], [1, 1], 1, act, [], ""
        )

    out, top, left, oh, ow = _sliding(m, conv.kernel_size[0], 1, run)
    const = bias.relu() if relu else bias
    return _Map(out.sub_(const[:, None, None].to(out.dtype)), const, top, left, oh, ow)


def _maxpool(m: _Map, k: int, s: int) -> _Map:
    """Max over windows commutes with subtracting a per-channel constant: pool `d` itself."""
    out, top, left, oh, ow = _sliding(m, k, s, lambda t: F.max_pool2d(t, k, s))
    return _Map(out, m.k, top, left, oh, ow)


def _crop_map(m: _Map, by: int) -> _Map:
    """Centre-crop by `by` on each side: the core shifts, clipped to the new extent."""
    if not by:
        return m
    h, w = m.h - 2 * by, m.w - 2 * by
    hc, wc = m.d.shape[-2:]
    y0, x0 = max(m.top - by, 0), max(m.left - by, 0)
    y1, x1 = min(m.top - by + hc, h), min(m.left - by + wc, w)
    return _Map(m.take(y0 + by, y1 + by, x0 + by, x1 + by), m.k, y0, x0, h, w)


def _cat(maps: list[_Map]) -> _Map:
    r0 = min(m.top for m in maps)
    c0 = min(m.left for m in maps)
    r1 = max(m.top + m.d.shape[-2] for m in maps)
    c1 = max(m.left + m.d.shape[-1] for m in maps)
    d = torch.cat([m.take(r0, r1, c0, c1) for m in maps], 1)
    return _Map(d, torch.cat([m.k for m in maps]), r0, c0, maps[0].h, maps[0].w)


def _inception(m: _Map, inc: Inception) -> _Map:
    def chain(x: _Map, block: nn.Sequential) -> _Map:
        for b in block:
            x = _maxpool(x, 3, 1) if isinstance(b, nn.MaxPool2d) else _conv(x, b[0])
        return x

    b1 = _conv(m, inc.b1[0])
    return _cat(
        [
            _crop_map(b1, 2),
            _crop_map(chain(m, inc.b3), 1),
            chain(m, inc.b5),
            _crop_map(chain(m, inc.bp), 1),
        ]
    )


@torch.no_grad()
def forward_zero_padded(net: MiniInception, x: torch.Tensor) -> torch.Tensor:
    """`net(pad_dense(x))` without computing the layers over the zero padding's interior.
    There every feature map is a per-channel constant (the network's response to zeros), so
    each layer runs on the part its input image reaches (plus its kernel's border) and the
    constant stands for the rest. Equal to the plain pass up to float rounding (the constant
    enters as a bias); the padding is a quarter of the plain pass's work for a 128-px crop,
    most of it for small crops. The layers are those of `MiniInception.features` and `fc`, in
    order; a network with batch norm is folded first."""
    net = fold_batchnorm(net)
    (top, _), (left, _) = GEOMETRY.padding(x.shape[-2]), GEOMETRY.padding(x.shape[-1])
    h, w = (sum(GEOMETRY.padding(n)) + n for n in x.shape[-2:])
    x = x.contiguous(memory_format=torch.channels_last)
    m = _Map(x, x.new_zeros(x.shape[1]), top, left, h, w)
    m = _maxpool(_conv(m, net.conv1[0]), 2, 2)
    m = _maxpool(_conv(m, net.conv2[0]), 2, 2)
    m = _maxpool(_inception(_conv(m, net.conv3[0]), net.inception4), 2, 2)
    m = _inception(m, net.inception5)
    for block in (net.conv6, net.conv7, net.conv8):
        m = _conv(m, block[0])
    m = _conv(m, net.fc, relu=False)
    return m.take(0, m.h, 0, m.w) + m.k[:, None, None]


def flops(fn: Callable[[], object]) -> int:
    """Floating-point operations `fn()` executes in convolutions and matrix products (2 per
    multiply-add), as torch's FLOP counter records them (so work skipped is not counted)."""
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        fn()
    return int(counter.get_total_flops())


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
