"""Masked multimodal fusion (paper eq. 1-2): the text token replaces [CLS]; image tokens see only
themselves and the text token."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def fusion_attention_mask(n_tokens: int, device: torch.device | None = None) -> torch.Tensor:
    """Boolean (n, n) mask M of the paper, True where attention is allowed.

    Row i (query) may attend to column j iff i == j or j == 0 (token 0 is the text token). The additive
    form used in softmax is 0 where True and -inf where False.
    """
    allowed = torch.eye(n_tokens, dtype=torch.bool, device=device)
    allowed[:, 0] = True
    return allowed


class TransformerLayer(nn.Module):
    """Pre-norm transformer layer: x + MHA(LN(x), mask); x + MLP(LN(x)). Tokens (B, N, D)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def attention(self, x: torch.Tensor, allowed: torch.Tensor | None) -> torch.Tensor:
        """Multi-head self-attention of (B, N, D) tokens; ``allowed``: (N, N) bool, True = may attend."""
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed)
        return self.out(y.transpose(1, 2).reshape(b, n, d))

    def text_anchored_attention(self, x: torch.Tensor) -> torch.Tensor:
        """``attention(x, fusion_attention_mask(N))`` in closed form, O(N) instead of O(N^2).

        Under the mask M, query i sees only key 0 (the text token) and key i, so its softmax has two
        terms: y_i = v_i + sigmoid(s_i0 - s_ii) (v_0 - v_i) with s_ij = q_i . k_j / sqrt(d_head). For
        i = 0 both terms are the same key and y_0 = v_0, which the formula also gives (weight 1/2 on
        v_0 - v_0 = 0). Scores and weights are computed in float32, as the fused SDPA kernels do.
        """
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).unbind(dim=2)  # (B, N, H, dh)
        acc = torch.promote_types(q.dtype, torch.float32)
        qf, kf, vf = q.to(acc), k.to(acc), v.to(acc)
        scale = (d // self.heads) ** -0.5
        s_self = (qf * kf).sum(-1)  # (B, N, H)
        s_text = (qf * kf[:, :1]).sum(-1)
        w_text = torch.sigmoid((s_text - s_self) * scale).unsqueeze(-1)  # (B, N, H, 1)
        y = torch.lerp(vf, vf[:, :1].expand_as(vf), w_text).to(v.dtype)
        return self.out(y.reshape(b, n, d))

    def forward(self, x: torch.Tensor, allowed: torch.Tensor | None = None,
                text_anchored: bool = False) -> torch.Tensor:
        """(B, N, D) -> (B, N, D). text_anchored: use the paper's fusion mask (closed form), ignoring ``allowed``."""
        h = self.norm1(x)
        x = x + (self.text_anchored_attention(h) if text_anchored else self.attention(h, allowed))
        return x + self.mlp(self.norm2(x))


class MaskedFusion(nn.Module):
    """Fuse a pooled text embedding with final-layer image tokens into (B, 1 + L, D) tokens.

    Proj_l, Proj_v: bias-free linear maps to D. With ``masked=False`` (ablations v1/v3/ViTSeg) the
    layers use full self-attention.
    """

    def __init__(self, text_dim: int, vision_dim: int, dim: int, layers: int, heads: int,
                 mlp_ratio: float = 4.0, masked: bool = True) -> None:
        super().__init__()
        self.masked = masked
        self.proj_text = nn.Linear(text_dim, dim, bias=False)
        self.proj_image = nn.Linear(vision_dim, dim, bias=False)
        self.layers = nn.ModuleList(TransformerLayer(dim, heads, mlp_ratio) for _ in range(layers))
        self.norm = nn.LayerNorm(dim)

    def forward(self, text: torch.Tensor, tokens: torch.Tensor,
                image_index: torch.Tensor | None = None) -> torch.Tensor:
        """text (K, Dt), tokens (B, L, Dv) -> (K, 1 + L, D). Prompt k reads image ``image_index[k]``
        (image_index: (K,) long); without it B must be K (one image per prompt) or 1 (broadcast)."""
        if image_index is None and tokens.shape[0] not in (1, text.shape[0]):
            raise ValueError(f"image batch {tokens.shape[0]} must be 1 or equal to the prompt count {text.shape[0]}"
                             " (or give image_index)")
        t = self.proj_text(text).unsqueeze(1)  # (K, 1, D)
        v = self.proj_image(tokens)  # (B, L, D), projected once per image
        if image_index is not None:
            v = v.index_select(0, image_index)
        elif v.shape[0] != t.shape[0]:
            v = v.expand(t.shape[0], -1, -1)
        x = torch.cat([t, v], dim=1)
        for layer in self.layers:
            # masked: M of fusion_attention_mask, evaluated in closed form (no N x N scores).
            x = layer(x, text_anchored=self.masked)
        return self.norm(x)
