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

    def _uses_bn(self) -> bool:
        return self.training or self.bn.running_var is None

    def pre_activation(self, x: torch.Tensor, channels: slice = slice(None), bias: bool = True) -> torch.Tensor:
        """The convolution alone, restricted to input channels ``channels`` of the weight (x holds just
        those channels), with or without the bias. In eval mode the BatchNorm is folded in.

        The conv is linear in its input, so for x = [a; b] along channels
        ``pre_activation(x) == pre_activation(a, slice(0, ca), False) + pre_activation(b, slice(ca, None))``;
        the decoder uses this to compute the image half of a [prompt; image] concatenation once per image.
        """
        c = self.conv
        if self._uses_bn():
            weight, b = c.weight, c.bias
        else:
            weight, b = self.folded()
        return F.conv2d(x, weight[:, channels], b if bias else None, c.stride, c.padding, c.dilation)

    def activation(self, pre: torch.Tensor) -> torch.Tensor:
        """BatchNorm (training) + ReLU of a pre_activation result."""
        if self._uses_bn():
            return F.relu(self.bn(pre))
        return F.relu(pre, inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.activation(self.pre_activation(x))


def upsample_like(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """Bilinear resize of x (B, C, h, w) to ref's spatial size."""
    if x.shape[-2:] == ref.shape[-2:]:
        return x
    return F.interpolate(x, size=ref.shape[-2:], mode="bilinear", align_corners=False)


def residual_add(h: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
    """h + skip, in place into h when no graph is recorded (h is a ReLU output, which autograd keeps)."""
    return h.add_(skip) if not torch.is_grad_enabled() else h + skip


class _ResidualUBlock(nn.Module):
    """Shared interface of RSU-L and RSU-4F: out = U(conv_in(x)) + conv_in(x).

    For an input that is a concatenation [prompt part; image part] (the decoder's case), ``image_term``
    computes the image part's share of ``conv_in`` once per image and ``joined`` finishes the block per
    prompt; together they equal ``forward(torch.cat([prompt_part, image_part], 1))`` (the conv is linear).
    """

    conv_in: ConvBNReLU

    def refine(self, hx_in: torch.Tensor) -> torch.Tensor:
        """The U-shaped part applied to conv_in's output, plus the residual."""
        raise NotImplementedError

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.refine(self.conv_in(x))

    def image_term(self, image_part: torch.Tensor, prompt_channels: int) -> torch.Tensor:
        """(B, C - prompt_channels, H, W) -> conv_in pre-activation share (B, cout, H, W), bias included."""
        return self.conv_in.pre_activation(image_part, slice(prompt_channels, None), bias=True)

    def joined(self, prompt_part: torch.Tensor, image_term: torch.Tensor) -> torch.Tensor:
        """(K, prompt_channels, H, W) and an image_term of 1 or K images -> (K, cout, H, W)."""
        conv = self.conv_in
        pre = conv.pre_activation(prompt_part, slice(0, prompt_part.shape[1]), bias=False)
        pre = pre.add_(image_term)  # in place is safe: a conv keeps its input, not its output, for backward
        return self.refine(conv.activation(pre))


class RSU(_ResidualUBlock):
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

    def refine(self, hx_in: torch.Tensor) -> torch.Tensor:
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
        return residual_add(h, hx_in)


class RSU4F(_ResidualUBlock):
    """RSU-4F: same topology with dilations 1, 2, 4, 8 instead of pooling (for low-resolution maps)."""

    def __init__(self, cin: int, mid: int, cout: int) -> None:
        super().__init__()
        self.conv_in = ConvBNReLU(cin, cout)
        self.enc = nn.ModuleList([ConvBNReLU(cout, mid, 1), ConvBNReLU(mid, mid, 2), ConvBNReLU(mid, mid, 4)])
        self.bottom = ConvBNReLU(mid, mid, 8)
        self.dec = nn.ModuleList([ConvBNReLU(2 * mid, mid, 4), ConvBNReLU(2 * mid, mid, 2),
                                  ConvBNReLU(2 * mid, cout, 1)])

    def refine(self, hx_in: torch.Tensor) -> torch.Tensor:
        skips = []
        h = hx_in
        for conv in self.enc:
            h = conv(h)
            skips.append(h)
        h = self.bottom(h)
        for i, conv in enumerate(self.dec):
            h = conv(torch.cat([h, skips[-1 - i]], dim=1))
        return residual_add(h, hx_in)


def RSU5(cin: int, mid: int, cout: int) -> RSU:  # noqa: N802 - the paper's block names
    return RSU(5, cin, mid, cout)


def RSU4(cin: int, mid: int, cout: int) -> RSU:  # noqa: N802
    return RSU(4, cin, mid, cout)
