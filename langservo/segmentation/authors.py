"""The authors' released CLIPU2Net (cjiang2/CLIPU2Net), module by module, under their tensor names.

``clip.*`` is OpenAI's CLIP (frozen), ``proj.x1/x2/x3/x_v/x_z`` bias-free projections to d_model,
``multimodal.0..n`` the masked fusion layers, ``blocks.d1..d4`` the U-shaped transformer decoder and
``saliency.*`` the mini U2-Net. Their checkpoint therefore loads by name, with no key mapping. The
model also offers the interface SegmentationPredictor uses (tokenize / encode_text / encode_image /
decode), so the servo loop, the suite and ``eval`` run it like our own CLIPU2Net.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from langservo.pixels import REFERENCE_WIDTH

from .config import CLIP_MEAN, CLIP_STD
from .mini_u2net import MiniU2Net
from .openai_clip import VIT_B16_ARCH, CLIPArch, OpenAICLIP, ResidualAttentionBlock

CLIP_PREFIX = "clip."
AUTHORS_OUTPUTS: tuple[str, ...] = ("S4", "S3", "S2", "S1", "S_fuse")  # their list order (outputs.0..4)


@dataclass(frozen=True)
class AuthorsConfig:
    """Hyper-parameters of the authors' CLIPU2Net (defaults: their released model on ViT-B/16).

    extract_layers: 0-based CLIP vision blocks feeding proj.x1..x3 (their [2, 5, 8]).
    heads: attention heads of the fusion and decoder layers (not visible in tensor shapes).
    mid_channels: RSU middle width (their n_channels // 4).
    """

    clip: CLIPArch = VIT_B16_ARCH
    d_model: int = 64
    heads: int = 8
    fusion_layers: int = 8
    extract_layers: tuple[int, ...] = (2, 5, 8)
    n_channels: int = 64
    mid_channels: int = 16
    image_size: int = REFERENCE_WIDTH
    image_mean: tuple[float, float, float] = CLIP_MEAN
    image_std: tuple[float, float, float] = CLIP_STD
    max_text_length: int = 77
    freeze_backbone: bool = True
    variant: str = field(default="authors", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "extract_layers", tuple(int(i) for i in self.extract_layers))
        if self.d_model % self.heads:
            raise ValueError(f"d_model={self.d_model} must be divisible by heads={self.heads}")
        layers = self.extract_layers
        if len(layers) != 3 or min(layers) < 0 or max(layers) >= self.clip.vision_layers:
            raise ValueError(f"extract_layers must be three 0-based blocks of the {self.clip.vision_layers}-block "
                             f"vision encoder, got {self.extract_layers}")
        if self.n_channels != self.d_model:
            raise ValueError(f"the authors' side head reads d4 directly: n_channels ({self.n_channels}) must equal "
                             f"d_model ({self.d_model})")
        if self.image_size % self.clip.vision_patch_size:
            raise ValueError(f"image_size {self.image_size} must be a multiple of the patch size "
                             f"{self.clip.vision_patch_size}")
        if self.clip.embed_dim != self.clip.text_width:
            raise ValueError(f"proj.x_z is Linear(text_width, d_model) on the projected text embedding: CLIP's "
                             f"embed_dim ({self.clip.embed_dim}) must equal its text width ({self.clip.text_width})")

    @property
    def decoder(self) -> str:
        return "authors"

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data.pop("variant")
        data["extract_layers"] = list(self.extract_layers)
        data["image_mean"], data["image_std"] = list(self.image_mean), list(self.image_std)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "AuthorsConfig":
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls) if f.init}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown AuthorsConfig fields {unknown}; known fields: {sorted(known)}")
        if "clip" in data:
            data["clip"] = CLIPArch.from_dict(data["clip"])
        for key in ("image_mean", "image_std"):
            if key in data:
                data[key] = tuple(float(x) for x in data[key])
        return cls(**data)

    @classmethod
    def from_checkpoint(cls, decoder: Mapping[str, torch.Tensor], clip: CLIPArch, **overrides: Any) -> "AuthorsConfig":
        """The decoder widths read from an authors' checkpoint's shapes (heads and extract layers are
        not in the shapes: their defaults unless overridden)."""
        try:
            d_model = int(decoder["proj.x1.weight"].shape[0])
            params: dict[str, Any] = dict(
                clip=clip, d_model=d_model,
                fusion_layers=len({k.split(".")[1] for k in decoder if k.startswith("multimodal.")}),
                n_channels=int(decoder["saliency.conv_in.conv.weight"].shape[0]),
                mid_channels=int(decoder["saliency.enc1.conv1.conv.weight"].shape[0]),
            )
        except KeyError as exc:
            raise ValueError(f"not a CLIPU2Net checkpoint in the authors' format: no tensor {exc}") from exc
        params.update(overrides)
        return cls(**params)


def fusion_mask(n_tokens: int, device: torch.device | None = None, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Additive (n, n) mask: 0 where query i may see key j (j == i or j == 0, the text token), else -inf."""
    allowed = torch.eye(n_tokens, dtype=torch.bool, device=device)
    allowed[:, 0] = True
    return torch.zeros(n_tokens, n_tokens, device=device, dtype=dtype).masked_fill_(~allowed, float("-inf"))


class DecoderLayer(ResidualAttentionBlock):
    """The authors' decoder/fusion layer: CLIP's block with exact GELU (dropout is off in eval)."""

    def __init__(self, width: int, heads: int) -> None:
        super().__init__(width, heads, activation=nn.GELU)


@dataclass
class AuthorsVisual:
    """CLIP vision features of B images, sequence-first (L, B, C) as the authors keep them."""

    pixel_values: torch.Tensor
    x_v: torch.Tensor
    skips: tuple[torch.Tensor, ...]  # x1, x2, x3

    @property
    def batch_size(self) -> int:
        return int(self.pixel_values.shape[0])

    def select(self, index: torch.Tensor) -> "AuthorsVisual":
        return AuthorsVisual(self.pixel_values.index_select(0, index), self.x_v.index_select(1, index),
                             tuple(s.index_select(1, index) for s in self.skips))


def _head_dtype(x: torch.Tensor) -> torch.Tensor:
    """A CLIP stored in bf16/fp16 still hands float32 to the decoder outside autocast."""
    if x.dtype != torch.float32 and not torch.is_autocast_enabled(x.device.type):
        return x.float()
    return x


class AuthorsCLIPU2Net(nn.Module):
    """The authors' CLIPU2Net. Trainable: everything but ``clip`` (1,687,113 parameters on ViT-B/16)."""

    def __init__(self, cfg: AuthorsConfig | None = None, tokenizer: Any = None) -> None:
        super().__init__()
        self.config = cfg = cfg or AuthorsConfig()
        self.clip = OpenAICLIP(cfg.clip)
        self.clip.visual.set_resolution(cfg.image_size)  # their interpolate_pos_embed(S, S), once at build
        self.clip.requires_grad_(False)
        d, vw = cfg.d_model, cfg.clip.vision_width
        self.proj = nn.ModuleDict({**{f"x{i + 1}": nn.Linear(vw, d, bias=False) for i in range(3)},
                                   "x_v": nn.Linear(vw, d, bias=False),
                                   "x_z": nn.Linear(cfg.clip.text_width, d, bias=False)})
        self.blocks = nn.ModuleDict({f"d{i}": DecoderLayer(d, cfg.heads) for i in range(1, 5)})
        self.multimodal = nn.Sequential(*[DecoderLayer(d, cfg.heads) for _ in range(cfg.fusion_layers)])
        self.saliency = MiniU2Net(cfg.n_channels, cfg.mid_channels, cfg.clip.vision_patch_size)
        self._tokenizer = tokenizer
        self.backbone_source = "random"  # "openai" once CLIP weights are loaded, "checkpoint" from a full file
        self.clip_source: str | None = None  # the CLIP file/folder/id the weights came from, when not a checkpoint

    # --- text -------------------------------------------------------------------------------
    @property
    def tokenizer(self) -> Any:
        if self._tokenizer is None:
            from .bpe import OpenAITokenizer

            self._tokenizer = OpenAITokenizer(context_length=self.config.clip.context_length)
        return self._tokenizer

    def tokenize(self, texts: Sequence[str]) -> dict[str, torch.Tensor]:
        """Prompts -> input_ids (K, context_length) int32 (OpenAI's BPE) and an all-ones attention_mask
        (kept for SegmentationPredictor's interface; OpenAI's CLIP uses no padding mask)."""
        ids = self.tokenizer(list(texts)).to(self.device)
        return {"input_ids": ids, "attention_mask": torch.ones_like(ids)}

    def encode_text(self, input_ids: torch.Tensor, attention_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(K, T) ids -> x_z (K, embed_dim), the projected end-of-text embedding (attention_mask unused)."""
        return _head_dtype(self.clip.encode_text(input_ids))

    # --- image / decoding ---------------------------------------------------------------------
    def encode_image(self, pixel_values: torch.Tensor) -> AuthorsVisual:
        """(B, 3, S, S) CLIP-normalised pixels -> last block output and blocks ``extract_layers``."""
        if pixel_values.ndim != 4 or pixel_values.shape[1] != 3:
            raise ValueError(f"pixel_values must be (B, 3, S, S), got {tuple(pixel_values.shape)}")
        x_v, skips = self.clip.encode_image(pixel_values, self.config.extract_layers)
        return AuthorsVisual(pixel_values, _head_dtype(x_v), tuple(_head_dtype(s) for s in skips))

    def decode_stages(self, visual: AuthorsVisual, x_z: torch.Tensor) -> dict[str, Any]:
        """Features of B images (B == 1 or K) and K text embeddings -> the authors' outputs
        [S4, S3, S2, S1, S_fuse] under "outputs", with the token stages (multimodal, d4..d1)."""
        k = x_z.shape[0]
        if visual.batch_size not in (1, k):
            raise ValueError(f"image batch {visual.batch_size} must be 1 or equal to the prompt count {k}")
        expand = (lambda t: t.expand(-1, k, -1)) if visual.batch_size != k else (lambda t: t)
        x = torch.cat([self.proj["x_z"](x_z)[None], expand(self.proj["x_v"](visual.x_v[1:]))])
        mask = fusion_mask(x.shape[0], x.device)
        for layer in self.multimodal:
            x = layer(x, mask)
        stages: dict[str, Any] = {"multimodal": x}
        h = stages["d4"] = self.blocks["d4"](x)
        for i in (3, 2, 1):  # all tokens of the skip, its class token included, join the chain
            h = stages[f"d{i}"] = self.blocks[f"d{i}"](h + expand(self.proj[f"x{i}"](visual.skips[i - 1])))
        pixels = visual.pixel_values if visual.batch_size == k else visual.pixel_values.expand(k, -1, -1, -1)
        maps = [self.token_map(stages[f"d{i}"]) for i in (1, 2, 3, 4)]
        stages["outputs"] = self.saliency(pixels, maps)
        return stages

    @staticmethod
    def token_map(tokens: torch.Tensor) -> torch.Tensor:
        """(1 + g*g, B, C) -> (B, C, g, g): drop token 0, patch tokens in row-major order."""
        n, b, c = tokens.shape
        g = round((n - 1) ** 0.5)
        if g * g != n - 1:
            raise ValueError(f"{n - 1} patch tokens do not form a square grid")
        return tokens[1:].reshape(g, g, b, c).permute(2, 3, 0, 1).contiguous()

    def forward_authors(self, pixel_values: torch.Tensor, input_ids: torch.Tensor) -> list[torch.Tensor]:
        """The authors' forward: (K, 3, S, S) or (1, 3, S, S) pixels and (K, T) ids -> [S4, S3, S2, S1, S_fuse]."""
        return self.decode_stages(self.encode_image(pixel_values), self.encode_text(input_ids))["outputs"]

    def decode(self, visual: AuthorsVisual, text_embeds: torch.Tensor, image_index: torch.Tensor | None = None) -> Any:
        """SegmentationPredictor's interface: CLIPU2NetOutput, logits (K, 5, S, S) as [S_fuse, S1, S2, S3, S4]."""
        from .model import CLIPU2NetOutput

        if image_index is not None:
            visual = visual.select(image_index.to(device=visual.x_v.device, dtype=torch.long))
        s4, s3, s2, s1, fuse = self.decode_stages(visual, text_embeds)["outputs"]
        logits = torch.cat([t.float() for t in (fuse, s1, s2, s3, s4)], dim=1)
        return CLIPU2NetOutput(logits=logits, active=(True,) * 5)

    def forward(self, pixel_values: torch.Tensor, text_embeds: torch.Tensor,
                image_index: torch.Tensor | None = None) -> Any:
        return self.decode(self.encode_image(pixel_values), text_embeds, image_index)

    # --- bookkeeping ------------------------------------------------------------------------
    @property
    def backbone(self) -> OpenAICLIP:
        return self.clip

    @property
    def device(self) -> torch.device:
        return self.proj["x_v"].weight.device

    def train(self, mode: bool = True) -> "AuthorsCLIPU2Net":
        super().train(mode)
        self.clip.eval()  # frozen CLIP, as their forward calls self.clip.eval()
        return self

    def head_modules(self) -> dict[str, nn.Module]:
        return {"proj": self.proj, "blocks": self.blocks, "multimodal": self.multimodal, "saliency": self.saliency}

    def decoder_state_dict(self) -> dict[str, torch.Tensor]:
        """The authors' checkpoint: every tensor but the ``clip.`` ones, in their file order."""
        return {k: v for k, v in self.state_dict().items() if not k.startswith(CLIP_PREFIX)}

    def save_pretrained(self, directory: Any, self_contained: bool | None = None) -> Any:
        """Our model folder (see authors_io.save_authors_folder). CLIP is stored when it has no source to
        be re-read from (or ``self_contained`` is True and no source is known); else the folder names
        ``clip_source``, which keeps a ViT-B/16 model folder at the decoder's 6.7 MB."""
        from .authors_io import save_authors_folder

        if self_contained is False and self.clip_source is None:
            raise ValueError("this model's CLIP weights have no source file to reference: save it self-contained")
        include = self.clip_source is None
        return save_authors_folder(self, directory, include_clip=include, clip_source=self.clip_source)

    def parameter_summary(self) -> dict[str, Any]:
        trainable = sum(p.numel() for p in self.parameters() if p.requires_grad)
        head = sum(p.numel() for m in self.head_modules().values() for p in m.parameters())
        return {
            "config": "authors", "variant": "authors",
            "trainable_params": trainable, "trainable_mb": round(trainable * 4 / 1e6, 3),
            "head_params": head, "head_mb": round(head * 4 / 1e6, 3),
            "backbone_params": sum(p.numel() for p in self.clip.parameters()),
            "backbone_frozen": True, "backbone": f"OpenAI CLIP ViT (width {self.config.clip.vision_width}, "
                                                 f"patch {self.config.clip.vision_patch_size})",
            "backbone_source": self.backbone_source, "image_size": self.config.image_size,
        }


def split_clip(state: Mapping[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """An authors' state_dict -> (decoder tensors, CLIP tensors without the ``clip.`` prefix)."""
    decoder = {k: v for k, v in state.items() if not k.startswith(CLIP_PREFIX)}
    clip = {k[len(CLIP_PREFIX):]: v for k, v in state.items() if k.startswith(CLIP_PREFIX)}
    return decoder, clip


_DECODER_KEY = re.compile(r"^(proj\.(x[123]|x_v|x_z)|blocks\.d[1-4]|multimodal\.\d+|saliency)\.")


def is_authors_state(state: Mapping[str, Any]) -> bool:
    """Whether the names look like the authors' decoder (proj.x1 ... saliency.*)."""
    return "proj.x_z.weight" in state and all(_DECODER_KEY.match(k) or k.startswith(CLIP_PREFIX) for k in state)
