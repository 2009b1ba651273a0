"""The authors' mini U2-Net (the ``saliency.*`` tensors of their CLIPU2Net checkpoint).

Its conv blocks are conv -> LayerNorm over channels -> exact GELU (not U2-Net's BatchNorm/ReLU, which
``rsu.py`` implements for our own variants). The image branch reads the CLIP-normalised input; the four
21x21 decoder maps enter through PrUp blocks and the decoder; the side heads are transposed convs back
to the input size. Outputs are [S4, S3, S2, S1, S_fuse], the authors' order.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class LayerNorm2d(nn.LayerNorm):
    """LayerNorm over the channels of each pixel of (B, C, H, W), in float32."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.layer_norm(x.permute(0, 2, 3, 1).float(), self.normalized_shape, self.weight, self.bias, self.eps)
        return y.permute(0, 3, 1, 2).to(x.dtype)


class ConvNormGELU(nn.Module):
    """3x3 conv (padding = dilation) -> LayerNorm2d -> GELU: the authors' U2netBasicBlock."""

    def __init__(self, cin: int, cout: int, dilation: int = 1, stride: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation)
        self.norm = LayerNorm2d(cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.gelu(self.norm(self.conv(x)))


def _up(x: torch.Tensor, like: torch.Tensor, align_corners: bool) -> torch.Tensor:
    return F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=align_corners)


class AuthorsRSU(nn.Module):
    """U2-Net's RSU-L (``dilated=False``: L-2 max-pools, top block dilated 2) or RSU-4F (``dilated=True``:
    no pooling, dilations 1, 2, 4, 8), named conv_in, conv1..convL, conv{L-1}d..conv1d; out = hx1d + hxin.
    Upsampling inside is bilinear with align_corners=True, as in the authors' blocks."""

    def __init__(self, height: int, cin: int, mid: int, cout: int, dilated: bool = False) -> None:
        super().__init__()
        self.height, self.dilated = height, dilated
        rates = [2 ** i for i in range(height)] if dilated else [1] * (height - 1) + [2]
        self.conv_in = ConvNormGELU(cin, cout)
        for i in range(1, height + 1):
            self.add_module(f"conv{i}", ConvNormGELU(cout if i == 1 else mid, mid, rates[i - 1]))
        for i in range(height - 1, 0, -1):
            self.add_module(f"conv{i}d", ConvNormGELU(2 * mid, cout if i == 1 else mid, rates[i - 1]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        hxin = self.conv_in(x)
        skips, h = [], hxin
        for i in range(1, self.height):
            if i > 1 and not self.dilated:
                h = F.max_pool2d(h, 2, stride=2, ceil_mode=True)
            h = getattr(self, f"conv{i}")(h)
            skips.append(h)
        h = getattr(self, f"conv{self.height}")(h)
        for i in range(self.height - 1, 0, -1):
            skip = skips[i - 1]
            if i < self.height - 1 and not self.dilated:
                h = _up(h, skip, align_corners=True)
            h = getattr(self, f"conv{i}d")(torch.cat([h, skip], dim=1))
        return h + hxin


class PrUp(nn.Module):
    """Upsample a decoder map to the encoder feature (bilinear, align_corners=True), concatenate
    [decoder map, feature] and apply one conv block."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = ConvNormGELU(2 * channels, channels)

    def forward(self, token_map: torch.Tensor, feature: torch.Tensor) -> torch.Tensor:
        return self.conv(torch.cat([_up(token_map, feature, align_corners=True), feature], dim=1))


class MiniU2Net(nn.Module):
    """(image (B, 3, S, S), maps [d1, d2, d3, d4] each (B, C, g, g)) -> [S4, S3, S2, S1, S_fuse] logits.

    Encoder at S/2, S/4, S/8: RSU5, RSU4, RSU4F; decoder RSU4F, RSU4, RSU5; side heads are transposed
    convs with kernel = stride = patch, patch/2, patch/4, patch/8 (S4 from d4 at the patch grid).
    """

    def __init__(self, channels: int = 64, mid: int = 16, patch: int = 16) -> None:
        super().__init__()
        if patch % 8:
            raise ValueError(f"the mini U2-Net's side heads need a patch size divisible by 8, got {patch}")
        c = channels
        self.side4 = nn.ConvTranspose2d(c, 1, patch, stride=patch)
        self.conv_in = ConvNormGELU(3, c, stride=2)
        self.enc1, self.prup1 = AuthorsRSU(5, c, mid, c), PrUp(c)
        self.enc2, self.prup2 = AuthorsRSU(4, c, mid, c), PrUp(c)
        self.enc3, self.prup3 = AuthorsRSU(4, c, mid, c, dilated=True), PrUp(c)
        self.dec3 = AuthorsRSU(4, 2 * c, mid, c, dilated=True)
        self.side3 = nn.ConvTranspose2d(c, 1, patch // 2, stride=patch // 2)
        self.dec2, self.side2 = AuthorsRSU(4, 2 * c, mid, c), nn.ConvTranspose2d(c, 1, patch // 4, stride=patch // 4)
        self.dec1, self.side1 = AuthorsRSU(5, 2 * c, mid, c), nn.ConvTranspose2d(c, 1, patch // 8, stride=patch // 8)
        self.outconv = nn.Conv2d(4, 1, 1)

    def encode(self, image: torch.Tensor, maps: list[torch.Tensor]) -> list[torch.Tensor]:
        """[e1, e2, e3] at S/2, S/4, S/8; maps d1, d2, d3 enter through prup1..3."""
        e1 = self.prup1(maps[0], self.enc1(self.conv_in(image)))
        e2 = self.prup2(maps[1], self.enc2(F.max_pool2d(e1, 2, stride=2, ceil_mode=True)))
        e3 = self.prup3(maps[2], self.enc3(F.max_pool2d(e2, 2, stride=2, ceil_mode=True)))
        return [e1, e2, e3]

    def forward(self, image: torch.Tensor, maps: list[torch.Tensor]) -> list[torch.Tensor]:
        height, width = image.shape[-2:]
        d4 = maps[3]
        e1, e2, e3 = self.encode(image, maps)
        x3 = self.dec3(torch.cat([_up(d4, e3, align_corners=False), e3], dim=1))
        x2 = self.dec2(torch.cat([_up(x3, e2, align_corners=False), e2], dim=1))
        x1 = self.dec1(torch.cat([_up(x2, e1, align_corners=False), e1], dim=1))
        sides = [self.side4(d4), self.side3(x3), self.side2(x2), self.side1(x1)]
        if sides[0].shape[-1] != width:  # only when S is not a multiple of the patch grid (never at 336)
            sides = [F.interpolate(s, size=(height, width), mode="bilinear", align_corners=False) for s in sides]
        return [*sides, self.outconv(torch.cat(sides, dim=1))]
