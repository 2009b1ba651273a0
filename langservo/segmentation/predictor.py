"""SegmentationPredictor: images + prompts -> saliency maps, owning all pre/post-processing."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from typing import Union

import numpy as np
import torch
import torch.nn.functional as F

from langservo.perception.base import check_prompts

from .model import CLIPU2Net, CLIPU2NetOutput

ImageInput = Union[str, os.PathLike, "PIL.Image.Image", np.ndarray]  # noqa: F821


def load_rgb(image: ImageInput) -> np.ndarray:
    """A path, PIL image or uint8 array (H,W), (H,W,1|3|4) -> (H, W, 3) uint8 RGB.

    Greyscale is replicated to three channels; alpha is dropped. Raises ValueError for an unreadable
    file, a zero-sized image, or an unsupported array, FileNotFoundError for a missing path.
    """
    from PIL import Image

    from langservo.imagefile import open_rgb, to_rgb8

    if isinstance(image, (str, os.PathLike)):
        image = open_rgb(image)  # 16-bit scaled to 8, a pixel-count limit, clear errors
    if isinstance(image, Image.Image):
        if image.width == 0 or image.height == 0:
            raise ValueError(f"image has zero size ({image.width}x{image.height})")
        return np.array(to_rgb8(image), dtype=np.uint8)
    if not isinstance(image, np.ndarray):
        raise TypeError(f"image must be a path, PIL image or numpy array, not {type(image).__name__}")
    arr = image
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)):
        raise ValueError(f"image array must be (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"image has zero size (shape {arr.shape})")
    if arr.dtype != np.uint8:
        raise ValueError(f"image array must be uint8 (0..255), got {arr.dtype}; "
                         "convert with (x * 255).astype(np.uint8)")
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    return np.ascontiguousarray(arr[:, :, :3])


def _stripped(prompts: str | Sequence[str]) -> list[str]:
    """Checked prompts (`check_prompts`), each stripped: the tokenizer's input and the text cache's key."""
    return [p.strip() for p in check_prompts(prompts)]


class SegmentationPredictor:
    """Run a CLIPU2Net on images of any size.

    dtype: torch.bfloat16 runs under autocast (fast on CPUs with AMX / on GPUs), None runs fp32.
    cast_backbone: with a reduced dtype, store a frozen CLIP backbone in that dtype (changes ``model``
        in place; False keeps it fp32 and pays a weight cast per frame).
    The image is encoded once for all K prompts; text embeddings are cached per prompt string.
    """

    def __init__(self, model: CLIPU2Net, device: str | torch.device = "cpu", dtype: torch.dtype | None = None,
                 cast_backbone: bool = True) -> None:
        if dtype not in (None, torch.float32, torch.bfloat16, torch.float16):
            raise ValueError(f"dtype must be None, torch.float32, torch.bfloat16 or torch.float16, not {dtype}")
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.dtype = None if dtype == torch.float32 else dtype
        if self.dtype is not None and cast_backbone and model.config.freeze_backbone:
            # In place (documented): autocast would otherwise re-cast every frozen CLIP weight per frame,
            # which costs more than the vision encoder's bf16 matmuls save. The model keeps working in
            # fp32 afterwards (backbone outputs are returned as fp32 outside autocast).
            model.backbone.cast_(self.dtype)
        self._text_cache: dict[str, torch.Tensor] = {}
        cfg = model.config
        self._mean = torch.tensor(cfg.image_mean, device=self.device).view(1, 3, 1, 1)
        self._std = torch.tensor(cfg.image_std, device=self.device).view(1, 3, 1, 1)

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.dtype)

    def clear_cache(self) -> None:
        """Forget cached text embeddings (call after changing the model's weights)."""
        self._text_cache.clear()

    def preprocess(self, rgb: np.ndarray) -> torch.Tensor:
        """(H, W, 3) uint8 -> (1, 3, S, S) CLIP-normalised float32 (bilinear resize, aspect not kept).

        The result is channels-last: the U2-Net convolutions then run in oneDNN's fast NHWC layout
        (about 2x in fp32 and 4x in bf16 over NCHW on CPUs).
        """
        s = self.model.config.image_size
        x = torch.from_numpy(rgb).to(self.device).permute(2, 0, 1)[None].float().div_(255.0)
        x = F.interpolate(x, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
        x = (x - self._mean) / self._std
        return x.contiguous(memory_format=torch.channels_last)

    @torch.inference_mode()
    def text_embeddings(self, prompts: Sequence[str]) -> torch.Tensor:
        """(K, text_dim) float32 embeddings, computing only prompts not yet cached."""
        missing = [p for p in dict.fromkeys(prompts) if p not in self._text_cache]
        if missing:
            with self._autocast():
                emb = self.model.encode_text(**self.model.tokenize(missing)).float()
            self._text_cache.update(zip(missing, emb))
        return torch.stack([self._text_cache[p] for p in prompts])

    @torch.inference_mode()
    def predict(self, image: ImageInput, prompts: str | Sequence[str]) -> np.ndarray:
        """Saliency maps S_fuse for each prompt: float32 (K, H, W) in [0, 1] at the input image size."""
        prompts = _stripped(prompts)
        rgb = load_rgb(image)
        return self.postprocess(self.logits(rgb, prompts).fuse, rgb.shape[:2])

    @torch.inference_mode()
    def logits(self, image: ImageInput, prompts: str | Sequence[str]) -> CLIPU2NetOutput:
        """All five maps before the sigmoid at the model's input size S: logits (K, 5, S, S)."""
        prompts = _stripped(prompts)
        text = self.text_embeddings(prompts)
        with self._autocast():
            visual = self.model.encode_image(self.preprocess(load_rgb(image)))
            return self.model.decode(visual, text)

    @staticmethod
    def postprocess(logits: torch.Tensor, size: tuple[int, int]) -> np.ndarray:
        """(K, S, S) logits -> float32 (K, H, W) probabilities: one bilinear resize of the whole batch
        to the image size (skipped when it already matches), then the sigmoid."""
        x = logits.float()
        if tuple(x.shape[-2:]) != tuple(size):
            x = F.interpolate(x[:, None], size=size, mode="bilinear", align_corners=False)[:, 0]
        return torch.sigmoid(x).clamp_(0.0, 1.0).cpu().numpy().astype(np.float32, copy=False)
