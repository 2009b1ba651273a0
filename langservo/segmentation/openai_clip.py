"""CLIP in OpenAI's module layout (``visual.*``, ``transformer.*``, ``token_embedding`` ...).

The authors of CLIPU2Net build their model on OpenAI's own CLIP code, so their checkpoint names the
CLIP tensors that way (``clip.visual.transformer.resblocks.0.attn.in_proj_weight``) and parity depends
on its exact computation: nn.MultiheadAttention with packed q/k/v, QuickGELU, sequence-first tensors,
and DINO's bicubic positional-embedding interpolation with a +0.1 scale offset. The architecture is
read from the tensors' shapes (as OpenAI's ``build_model`` does), so any ViT CLIP in this layout loads.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn


class LayerNorm(nn.LayerNorm):
    """LayerNorm computed in float32 whatever the input dtype (OpenAI's fp16 handling)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.float()).to(x.dtype)


class QuickGELU(nn.Module):
    """x * sigmoid(1.702 x): the activation CLIP was trained with."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(1.702 * x)


class ResidualAttentionBlock(nn.Module):
    """Pre-LN transformer layer on sequence-first (L, B, C) tokens: x + attn(ln_1 x); x + mlp(ln_2 x).

    ``activation`` is QuickGELU in CLIP and exact GELU in the CLIPU2Net decoder layers; ``mask`` is an
    additive float (L, L) mask or None. The tensor names are OpenAI's (attn.in_proj_weight, mlp.c_fc ...).
    """

    def __init__(self, width: int, heads: int, activation: type[nn.Module] = QuickGELU, mlp_ratio: int = 4) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(width, heads)
        self.ln_1 = LayerNorm(width)
        self.mlp = nn.Sequential(OrderedDict([
            ("c_fc", nn.Linear(width, width * mlp_ratio)),
            ("gelu", activation()),
            ("c_proj", nn.Linear(width * mlp_ratio, width)),
        ]))
        self.ln_2 = LayerNorm(width)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        h = self.ln_1(x)
        m = None if mask is None else mask.to(dtype=h.dtype, device=h.device)
        x = x + self.attn(h, h, h, need_weights=False, attn_mask=m)[0]
        return x + self.mlp(self.ln_2(x))


class Transformer(nn.Module):
    """``resblocks``: a stack of ResidualAttentionBlock sharing one optional additive mask."""

    def __init__(self, width: int, layers: int, heads: int) -> None:
        super().__init__()
        self.resblocks = nn.Sequential(*[ResidualAttentionBlock(width, heads) for _ in range(layers)])

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None,
                keep: Sequence[int] = ()) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """-> (output, outputs of the blocks with 0-based indices in ``keep``, ascending)."""
        kept = []
        for i, block in enumerate(self.resblocks):
            x = block(x, mask)
            if i in keep:
                kept.append(x)
        return x, kept


@dataclass(frozen=True)
class CLIPArch:
    """A ViT CLIP's hyper-parameters, as OpenAI's build_model reads them from the state_dict."""

    embed_dim: int
    image_resolution: int
    vision_layers: int
    vision_width: int
    vision_patch_size: int
    context_length: int
    vocab_size: int
    text_width: int
    text_layers: int

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"CLIPArch.{name} must be a positive integer, got {value!r}")

    @property
    def vision_heads(self) -> int:
        return max(1, self.vision_width // 64)  # OpenAI: width // 64 heads of 64 channels

    @property
    def text_heads(self) -> int:
        return max(1, self.text_width // 64)

    def to_dict(self) -> dict[str, int]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "CLIPArch":
        return cls(**{k: int(v) for k, v in data.items()})

    @classmethod
    def from_state_dict(cls, sd: Mapping[str, torch.Tensor]) -> "CLIPArch":
        """Read the architecture from OpenAI-named tensors (raises ValueError naming a missing key)."""
        need = ("visual.conv1.weight", "visual.positional_embedding", "text_projection",
                "positional_embedding", "token_embedding.weight", "ln_final.weight")
        missing = [k for k in need if k not in sd]
        if missing:
            raise ValueError(f"not a ViT CLIP state_dict in OpenAI's layout: no {', '.join(missing)} "
                             "(a ResNet CLIP or another layout is not supported)")
        conv = sd["visual.conv1.weight"]
        n_pos = sd["visual.positional_embedding"].shape[-2]  # [N+1, C] or, interpolated, [1, N+1, C]
        grid = round((n_pos - 1) ** 0.5)
        return cls(
            embed_dim=int(sd["text_projection"].shape[1]),
            image_resolution=int(conv.shape[-1]) * grid,
            vision_layers=_count_blocks(sd, "visual.transformer.resblocks."),
            vision_width=int(conv.shape[0]),
            vision_patch_size=int(conv.shape[-1]),
            context_length=int(sd["positional_embedding"].shape[0]),
            vocab_size=int(sd["token_embedding.weight"].shape[0]),
            text_width=int(sd["ln_final.weight"].shape[0]),
            text_layers=_count_blocks(sd, "transformer.resblocks."),
        )


def _count_blocks(sd: Mapping[str, torch.Tensor], prefix: str) -> int:
    return len({k[len(prefix):].split(".")[0] for k in sd if k.startswith(prefix)})


# openai/CLIP ViT-B/16 (what the authors' released decoder was trained on).
VIT_B16_ARCH = CLIPArch(embed_dim=512, image_resolution=224, vision_layers=12, vision_width=768,
                        vision_patch_size=16, context_length=77, vocab_size=49408, text_width=512, text_layers=12)


def interpolate_pos_embed(pos: torch.Tensor, patch: int, size: int) -> torch.Tensor:
    """Positional embedding [N+1, C] for a ``size`` px square input (DINO's rule, as the authors use it).

    The patch grid g0 is resampled bicubically with ``scale_factor = (g + 0.1) / g0`` (not ``size=g``:
    the +0.1 shifts the sampling grid, and parity depends on it), giving [1, g*g + 1, C] with the class
    position kept. Returned unchanged when the grid already fits (then it keeps its own shape).
    """
    grid = (size - patch) // patch + 1
    n0 = pos.shape[-2] - 1
    if grid * grid == n0:
        return pos
    pos2 = pos.reshape(-1, pos.shape[-1])
    dim, g0 = pos2.shape[-1], math.sqrt(n0)
    patches = pos2[1:].reshape(1, int(g0), int(g0), dim).permute(0, 3, 1, 2)
    scale = (grid + 0.1) / g0
    patches = F.interpolate(patches, scale_factor=(scale, scale), mode="bicubic", align_corners=False)
    if patches.shape[-2:] != (grid, grid):
        raise ValueError(f"positional-embedding interpolation gave {tuple(patches.shape[-2:])}, not {grid}x{grid}")
    patches = patches.permute(0, 2, 3, 1).reshape(1, -1, dim)
    return torch.cat([pos2[:1].unsqueeze(0), patches], dim=1)


class VisionTransformer(nn.Module):
    """OpenAI's ViT: conv1 patches, class token, positional embedding, ln_pre, resblocks (ln_post/proj
    are kept for the names but CLIPU2Net does not use them)."""

    def __init__(self, arch: CLIPArch) -> None:
        super().__init__()
        w, p = arch.vision_width, arch.vision_patch_size
        self.patch_size = p
        self.conv1 = nn.Conv2d(3, w, kernel_size=p, stride=p, bias=False)
        scale = w ** -0.5
        self.class_embedding = nn.Parameter(scale * torch.randn(w))
        self.positional_embedding = nn.Parameter(scale * torch.randn((arch.image_resolution // p) ** 2 + 1, w))
        self.ln_pre = LayerNorm(w)
        self.transformer = Transformer(w, arch.vision_layers, arch.vision_heads)
        self.ln_post = LayerNorm(w)
        self.proj = nn.Parameter(scale * torch.randn(w, arch.embed_dim))

    def set_resolution(self, size: int) -> None:
        """Replace the positional embedding by its interpolation for ``size`` px (see interpolate_pos_embed)."""
        pos = interpolate_pos_embed(self.positional_embedding.detach(), self.patch_size, size)
        if pos is not self.positional_embedding:
            self.positional_embedding = nn.Parameter(pos.clone(), requires_grad=self.positional_embedding.requires_grad)

    def forward(self, x: torch.Tensor, keep: Sequence[int] = ()) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """(B, 3, S, S) -> (last block's output (L, B, C), outputs of blocks ``keep``), sequence-first."""
        x = self.conv1(x.to(self.conv1.weight.dtype))
        x = x.reshape(x.shape[0], x.shape[1], -1).permute(0, 2, 1)
        cls = self.class_embedding.to(x.dtype) + torch.zeros(x.shape[0], 1, x.shape[-1], dtype=x.dtype, device=x.device)
        x = torch.cat([cls, x], dim=1)
        pos = self.positional_embedding.to(x.dtype)
        if pos.shape[-2] != x.shape[1]:
            raise ValueError(f"input of {x.shape[1] - 1} patches but a positional embedding for {pos.shape[-2] - 1}: "
                             "set the model's resolution to the input size")
        x = self.ln_pre(x + pos)
        return self.transformer(x.permute(1, 0, 2), keep=keep)


class OpenAICLIP(nn.Module):
    """OpenAI's ViT CLIP with its state_dict names; encode_text gives the projected end-of-text embedding."""

    def __init__(self, arch: CLIPArch) -> None:
        super().__init__()
        self.arch = arch
        self.visual = VisionTransformer(arch)
        self.transformer = Transformer(arch.text_width, arch.text_layers, arch.text_heads)
        self.token_embedding = nn.Embedding(arch.vocab_size, arch.text_width)
        self.positional_embedding = nn.Parameter(torch.empty(arch.context_length, arch.text_width).normal_(std=0.01))
        self.ln_final = LayerNorm(arch.text_width)
        projection = torch.empty(arch.text_width, arch.embed_dim).normal_(std=arch.text_width ** -0.5)
        self.text_projection = nn.Parameter(projection)
        self.logit_scale = nn.Parameter(torch.ones([]) * math.log(1 / 0.07))
        causal = torch.full((arch.context_length, arch.context_length), float("-inf")).triu_(1)
        self.register_buffer("causal_mask", causal, persistent=False)

    def cast_(self, dtype: torch.dtype) -> "OpenAICLIP":
        """Store the weights in ``dtype`` in place, the LayerNorms' in float32 (they compute in float32,
        as in OpenAI's fp16 model)."""
        self.to(dtype)
        for module in self.modules():
            if isinstance(module, nn.LayerNorm):
                module.float()
        return self

    def encode_text(self, input_ids: torch.Tensor) -> torch.Tensor:
        """(K, context_length) ids -> (K, embed_dim): ln_final at the end-of-text token (the largest id),
        times text_projection. No padding mask: OpenAI's CLIP relies on the causal mask alone."""
        dtype = self.text_projection.dtype
        x = self.token_embedding(input_ids).to(dtype) + self.positional_embedding.to(dtype)
        x, _ = self.transformer(x.permute(1, 0, 2), mask=self.causal_mask)
        x = self.ln_final(x.permute(1, 0, 2))
        x = x[torch.arange(x.shape[0], device=x.device), input_ids.argmax(dim=-1)]
        return x @ self.text_projection

    def encode_image(self, pixel_values: torch.Tensor,
                     keep: Sequence[int] = ()) -> tuple[torch.Tensor, list[torch.Tensor]]:
        return self.visual(pixel_values, keep)


def build_openai_clip(state: Mapping[str, torch.Tensor], image_size: int | None = None,
                      dtype: torch.dtype = torch.float32) -> OpenAICLIP:
    """An OpenAICLIP holding ``state`` (OpenAI names; architecture from its shapes), cast to ``dtype``,
    its positional embedding interpolated for ``image_size`` px (None: the native resolution)."""
    arch = CLIPArch.from_state_dict(state)
    model = OpenAICLIP(arch)
    load_openai_state(model, state, dtype)
    if image_size is not None:
        model.visual.set_resolution(image_size)
    return model.eval()


CLIP_EXTRA_KEYS = ("input_resolution", "context_length", "vocab_size")  # scalars in OpenAI's JIT archive


def load_openai_state(model: OpenAICLIP, state: Mapping[str, torch.Tensor], dtype: torch.dtype = torch.float32) -> None:
    """Copy OpenAI-named tensors into ``model`` (cast to ``dtype``); the positional embedding may be the
    native [N+1, C] or an interpolated [1, N'+1, C]. Raises ValueError listing missing/unexpected names."""
    state = {k: v for k, v in state.items() if k not in CLIP_EXTRA_KEYS}
    pos = state.get("visual.positional_embedding")
    if pos is not None and tuple(pos.shape) != tuple(model.visual.positional_embedding.shape):
        model.visual.positional_embedding = nn.Parameter(torch.empty(pos.shape, dtype=dtype))
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = [f"{k} {tuple(state[k].shape)} vs {tuple(v.shape)}" for k, v in expected.items()
             if k in state and tuple(state[k].shape) != tuple(v.shape)]
    if missing or unexpected or wrong:
        raise ValueError("CLIP weights do not fit OpenAI's ViT layout: "
                         + "; ".join(f"{what}: {', '.join(names[:8])}{' ...' if len(names) > 8 else ''}"
                                     for what, names in (("missing", missing), ("unexpected", unexpected),
                                                         ("shape", wrong)) if names))
    model.to(dtype)
    model.load_state_dict({k: v.to(dtype) for k, v in state.items()}, strict=True)
