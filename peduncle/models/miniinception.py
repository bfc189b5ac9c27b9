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
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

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


def conv_flops(model: nn.Module, height: int, width: int) -> int:
    """Multiply-adds x 2 of the convolutions of one forward pass on a (1, 3, height, width)
    input, counted from the layers' shapes (hooks record each output's size)."""
    total = 0

    def count(mod: nn.Module, _inp: tuple, out: torch.Tensor) -> None:
        nonlocal total
        kh, kw = mod.kernel_size
        total += 2 * out.numel() * (mod.in_channels // mod.groups) * kh * kw

    hooks = [m.register_forward_hook(count) for m in model.modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.no_grad():
            model(torch.zeros(1, 3, height, width))
    finally:
        for h in hooks:
            h.remove()
    return total


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
