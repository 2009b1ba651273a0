"""Segmentation decoders of CLIPU2Net and its ablations.

All decoders map (visual features of B images, fused tokens of K prompts) to logits (K, 5, S, S) in the
order [S_fuse, S1, S2, S3, S4]. B may be 1 with K prompts: the image-only work (U2-Net encoder, the
U-shaped transformer decoder, the PrUp blocks, and the image half of each decoder block's first conv)
then runs once and is broadcast to the K prompts.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .backbone import VisualFeatures
from .config import CLIPU2NetConfig
from .fusion import TransformerLayer
from .rsu import RSU4, RSU4F, RSU5, ConvBNReLU, upsample_like

N_OUTPUTS = 5  # fuse, S1, S2, S3, S4


def tokens_to_map(tokens: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """(B, L, D) patch tokens -> (B, D, h, w) feature map (a channels-last view, no copy)."""
    b, n, d = tokens.shape
    h, w = grid
    if n != h * w:
        raise ValueError(f"{n} tokens do not fill a {h}x{w} patch grid")
    return tokens.reshape(b, h, w, d).permute(0, 3, 1, 2)


def resize(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


def at_least_fp32(x: torch.Tensor) -> torch.Tensor:
    """bf16/fp16 -> float32; float32/float64 unchanged."""
    return x.to(torch.promote_types(x.dtype, torch.float32))


def fuse_1x1(conv: nn.Conv2d, maps: torch.Tensor) -> torch.Tensor:
    """``conv(maps)`` computed in the dtype of ``maps``: autocast would round the float32 side maps to
    bf16 for a 4-channel 1x1 conv that costs nothing in float32."""
    with torch.autocast(maps.device.type, enabled=False):
        bias = conv.bias.to(maps.dtype) if conv.bias is not None else None
        return F.conv2d(maps, conv.weight.to(maps.dtype), bias)


class TokenDecoder(nn.Module):
    """CLIPSeg's U-shaped transformer decoder over CLIP activations (deepest first).

    a_k = Block_k(Proj_k(X^k) + a_{k+1}), starting from ``start`` (None -> 0). Returns the token maps
    for the extract layers in ascending order (e.g. blocks 3, 6, 9), each (B, L, D).
    """

    def __init__(self, vision_dim: int, dim: int, heads: int, mlp_ratio: float, n_levels: int = 3) -> None:
        super().__init__()
        self.reduce = nn.ModuleList(nn.Linear(vision_dim, dim) for _ in range(n_levels))
        self.blocks = nn.ModuleList(TransformerLayer(dim, heads, mlp_ratio) for _ in range(n_levels))

    def forward(self, activations: tuple[torch.Tensor, ...], start: torch.Tensor | None = None) -> list[torch.Tensor]:
        a = start
        outs: list[torch.Tensor] = []
        # reduce[i] / blocks[i] belong to activations[i]; walk from the deepest level to the shallowest.
        for i in reversed(range(len(activations))):
            x = self.reduce[i](activations[i])
            a = x if a is None else x + a
            a = self.blocks[i](a)
            outs.append(a)
        return outs[::-1]


@dataclass
class ImageTerms:
    """Per-image share of the decoder RSU blocks' first convolutions (pre-activation, bias included),
    each (B, C, H', W') at H/2, H/4, H/8 for dec1, dec2, dec3."""

    dec1: torch.Tensor
    dec2: torch.Tensor
    dec3: torch.Tensor


class PrUp(nn.Module):
    """Projection-Upsample: 1x1-project a token map, upsample it bilinearly to a CNN feature, concatenate,
    and refine with an RSU block. (B, D, h, w), (B, C, H', W') -> (B, C, H', W')."""

    def __init__(self, dim: int, channels: int, block: nn.Module) -> None:
        super().__init__()
        self.proj = nn.Conv2d(dim, channels, 1, bias=False)
        self.block = block

    def forward(self, token_map: torch.Tensor, feature: torch.Tensor) -> torch.Tensor:
        t = upsample_like(self.proj(token_map), feature)
        return self.block(torch.cat([t, feature], dim=1))


class U2NetDecoder(nn.Module):
    """The paper's decoder: mini U2-Net (RSU5/RSU4/RSU4F at H/2, H/4, H/8) + U-shaped transformer decoder.

    F^i_e: U2-Net encoder features; F'^i_e = PrUp(X'^k_v, F^i_e) (image only);
    F^3_d = RSU4F([F'^3_e; X'_L]); F^2_d = RSU4([F'^2_e; up F^3_d]); F^1_d = RSU5([F'^1_e; up F^2_d]);
    S3, S2, S1 from F^3_d, F^2_d, F^1_d; S4 from the fused tokens X'_L; S_fuse = 1x1 conv of [S1..S4].
    """

    def __init__(self, cfg: CLIPU2NetConfig, vision_dim: int) -> None:
        super().__init__()
        d, c, m = cfg.fusion_dim, cfg.rsu_channels, cfg.rsu_mid
        self.tokens = TokenDecoder(vision_dim, d, cfg.decoder_heads, cfg.mlp_ratio)
        self.stem = ConvBNReLU(3, c, stride=2)  # learned H -> H/2 downsampling of the RGB input
        self.enc1, self.enc2, self.enc3 = RSU5(c, m, c), RSU4(c, m, c), RSU4F(c, m, c)
        self.prup1 = PrUp(d, c, RSU5(2 * c, m, c))
        self.prup2 = PrUp(d, c, RSU4(2 * c, m, c))
        self.prup3 = PrUp(d, c, RSU4F(2 * c, m, c))
        self.dec3 = RSU4F(c + d, m, c)
        self.dec2 = RSU4(2 * c, m, c)
        self.dec1 = RSU5(2 * c, m, c)
        self.side1, self.side2, self.side3 = (nn.Conv2d(c, 1, 3, padding=1) for _ in range(3))
        self.side4 = nn.Conv2d(d, 1, 1)
        self.fuse = nn.Conv2d(4, 1, 1)

    def image_features(self, visual: VisualFeatures) -> list[torch.Tensor]:
        """Text-independent part: [F'^1_e, F'^2_e, F'^3_e] for the B images."""
        t3, t6, t9 = (tokens_to_map(a, visual.grid) for a in self.tokens(visual.activations))
        f1 = self.enc1(self.stem(visual.pixel_values))
        f2 = self.enc2(F.max_pool2d(f1, 2, ceil_mode=True))
        f3 = self.enc3(F.max_pool2d(f2, 2, ceil_mode=True))
        return [self.prup1(t3, f1), self.prup2(t6, f2), self.prup3(t9, f3)]

    def image_terms(self, visual: VisualFeatures) -> ImageTerms:
        """Everything the decoder computes from the B images alone, once for any number of prompts.

        Each decoder RSU block reads [prompt map; F'^i_e]; its first conv is linear, so the F'^i_e half
        of it is evaluated here on the B images instead of on K broadcast copies.
        """
        e1, e2, e3 = self.image_features(visual)
        c = e1.shape[1]
        return ImageTerms(
            dec1=self.dec1.image_term(e1, self.dec1.conv_in.conv.in_channels - c),
            dec2=self.dec2.image_term(e2, self.dec2.conv_in.conv.in_channels - c),
            dec3=self.dec3.image_term(e3, self.dec3.conv_in.conv.in_channels - c),
        )

    def forward(self, visual: VisualFeatures, fused: torch.Tensor, image_index: torch.Tensor | None = None
                ) -> torch.Tensor:
        """(B images, K fused token sets) -> (K, 5, S, S) logits, float32 (also under autocast).

        Prompt k reads image ``image_index[k]`` ((K,) long; None: B == K or B == 1). The image terms are
        computed on the B images either way and only then gathered to the K prompts."""
        size = tuple(visual.pixel_values.shape[-2:])
        terms = self.image_terms(visual)
        if image_index is not None:
            terms = ImageTerms(*(t.index_select(0, image_index) for t in (terms.dec1, terms.dec2, terms.dec3)))
        # (K, D, h, w), copied channels-last so that the per-prompt convolutions and resizes below all
        # stay in oneDNN's fast NHWC layout (an NCHW operand anywhere converts the whole chain).
        x_l = tokens_to_map(fused[:, 1:], visual.grid).contiguous(memory_format=torch.channels_last)
        d3 = self.dec3.joined(upsample_like(x_l, terms.dec3), terms.dec3)
        d2 = self.dec2.joined(upsample_like(d3, terms.dec2), terms.dec2)
        d1 = self.dec1.joined(upsample_like(d2, terms.dec1), terms.dec1)
        # The one-channel side maps are resized (and fused) in float32: the output logits keep no bf16
        # rounding, and single-channel bilinear upsampling is faster in float32 than in bf16 on CPUs.
        side_maps = (self.side1(d1), self.side2(d2), self.side3(d3), self.side4(x_l))
        sides = [resize(at_least_fp32(s), size) for s in side_maps]
        stacked = torch.cat(sides, dim=1)  # (K, 4, S, S): [S1, S2, S3, S4]
        return torch.cat([fuse_1x1(self.fuse, stacked), stacked], dim=1)


class CoarseDecoder(nn.Module):
    """Ablation 'coarse' (v2/v3): the U-shaped transformer decoder alone, at patch resolution.

    The chain starts from the fused image tokens (where CLIPSeg applied FiLM); S3, S2, S1 come from the
    levels of blocks 9, 6, 3, S4 from the fused tokens; all are upsampled bilinearly to S.
    """

    def __init__(self, cfg: CLIPU2NetConfig, vision_dim: int) -> None:
        super().__init__()
        d = cfg.fusion_dim
        self.tokens = TokenDecoder(vision_dim, d, cfg.decoder_heads, cfg.mlp_ratio)
        self.sides = nn.ModuleList(nn.Linear(d, 1) for _ in range(4))  # S1, S2, S3, S4
        self.fuse = nn.Conv2d(4, 1, 1)

    def forward(self, visual: VisualFeatures, fused: torch.Tensor, image_index: torch.Tensor | None = None
                ) -> torch.Tensor:
        size = tuple(visual.pixel_values.shape[-2:])
        if image_index is not None:
            visual = visual.select(image_index)
        # The projections of 1 image's activations broadcast in the sum with the K-prompt chain.
        levels = self.tokens(visual.activations, start=fused[:, 1:])  # blocks (3, 6, 9) -> S1, S2, S3
        maps = [tokens_to_map(head(x), visual.grid) for head, x in zip(self.sides, [*levels, fused[:, 1:]])]
        sides = [resize(s, size) for s in maps]
        fuse = self.fuse(torch.cat(sides, dim=1))
        return torch.cat([fuse, *sides], dim=1)


class ExtremeDecoder(nn.Module):
    """Ablation 'extreme' (Bare / ViTSeg-like): one 1x1 conv on the fused tokens, upsampled to S.

    The single map fills all five output slots so the output layout stays the same.
    """

    def __init__(self, cfg: CLIPU2NetConfig, vision_dim: int) -> None:
        super().__init__()
        self.head = nn.Conv2d(cfg.fusion_dim, 1, 1)

    def forward(self, visual: VisualFeatures, fused: torch.Tensor, image_index: torch.Tensor | None = None
                ) -> torch.Tensor:
        size = tuple(visual.pixel_values.shape[-2:])  # the head reads the fused tokens only: no gather needed
        s = resize(self.head(tokens_to_map(fused[:, 1:], visual.grid)), size)
        return s.expand(-1, N_OUTPUTS, -1, -1)


DECODERS: dict[str, type[nn.Module]] = {"u2net": U2NetDecoder, "coarse": CoarseDecoder, "extreme": ExtremeDecoder}

# Which output slots [fuse, S1, S2, S3, S4] are distinct maps, per decoder kind.
ACTIVE_OUTPUTS: dict[str, tuple[bool, ...]] = {
    "u2net": (True, True, True, True, True),
    "coarse": (True, True, True, True, True),
    "extreme": (True, False, False, False, False),
}
