"""Residual U-blocks of U2-Net (Qin et al. 2020): RSU-L with L-1 poolings, and RSU-4F with dilations."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ConvBNReLU(nn.Module):
    """3x3 conv (optionally dilated / strided) + BatchNorm + ReLU.

    In eval mode the BatchNorm is folded into the conv weights on the fly (exact; saves a pass over
    the activations, which dominates at H/2 on CPUs); training uses the BatchNorm as usual.
    """

    def __init__(self, cin: int, cout: int, dilation: int = 1, stride: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation)
        self.bn = nn.BatchNorm2d(cout)

    def folded(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Conv weight and bias with the BatchNorm's running statistics folded in."""
        bn = self.bn
        scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
        weight = self.conv.weight * scale.view(-1, 1, 1, 1)
        bias = (self.conv.bias - bn.running_mean) * scale + bn.bias
        return weight, bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training or self.bn.running_var is None:
            return F.relu(self.bn(self.conv(x)))
        weight, bias = self.folded()
        c = self.conv
        return F.relu(F.conv2d(x, weight, bias, c.stride, c.padding, c.dilation), inplace=True)


def upsample_like(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """Bilinear resize of x (B, C, h, w) to ref's spatial size."""
    if x.shape[-2:] == ref.shape[-2:]:
        return x
    return F.interpolate(x, size=ref.shape[-2:], mode="bilinear", align_corners=False)


class RSU(nn.Module):
    """RSU-L: an input conv, then a small U-Net of depth ``height`` whose output is added to it.

    (B, cin, H, W) -> (B, cout, H, W). Odd sizes are handled by resizing in the decoder path.
    """

    def __init__(self, height: int, cin: int, mid: int, cout: int) -> None:
        super().__init__()
        if height < 2:
            raise ValueError("RSU height must be >= 2")
        self.conv_in = ConvBNReLU(cin, cout)
        self.enc = nn.ModuleList([ConvBNReLU(cout, mid)] + [ConvBNReLU(mid, mid) for _ in range(height - 2)])
        self.bottom = ConvBNReLU(mid, mid, dilation=2)
        self.dec = nn.ModuleList([ConvBNReLU(2 * mid, mid) for _ in range(height - 2)] + [ConvBNReLU(2 * mid, cout)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        hx_in = self.conv_in(x)
        skips = []
        h = hx_in
        for i, conv in enumerate(self.enc):
            if i > 0:
                h = F.max_pool2d(h, 2, ceil_mode=True)
            h = conv(h)
            skips.append(h)
        h = self.bottom(h)
        for i, conv in enumerate(self.dec):
            skip = skips[-1 - i]
            h = conv(torch.cat([upsample_like(h, skip), skip], dim=1))
        return h + hx_in


class RSU4F(nn.Module):
    """RSU-4F: same topology with dilations 1, 2, 4, 8 instead of pooling (for low-resolution maps)."""

    def __init__(self, cin: int, mid: int, cout: int) -> None:
        super().__init__()
        self.conv_in = ConvBNReLU(cin, cout)
        self.enc = nn.ModuleList([ConvBNReLU(cout, mid, 1), ConvBNReLU(mid, mid, 2), ConvBNReLU(mid, mid, 4)])
        self.bottom = ConvBNReLU(mid, mid, 8)
        self.dec = nn.ModuleList([ConvBNReLU(2 * mid, mid, 4), ConvBNReLU(2 * mid, mid, 2), ConvBNReLU(2 * mid, cout, 1)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        hx_in = self.conv_in(x)
        skips = []
        h = hx_in
        for conv in self.enc:
            h = conv(h)
            skips.append(h)
        h = self.bottom(h)
        for i, conv in enumerate(self.dec):
            h = conv(torch.cat([h, skips[-1 - i]], dim=1))
        return h + hx_in


def RSU5(cin: int, mid: int, cout: int) -> RSU:  # noqa: N802 - the paper's block names
    return RSU(5, cin, mid, cout)


def RSU4(cin: int, mid: int, cout: int) -> RSU:  # noqa: N802
    return RSU(4, cin, mid, cout)
