"""The perception interface shared by all front-ends."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

# Ground-truth mask of what a phrase refers to in the current frame: phrase -> (H, W) bool.
MaskLookup = Callable[[str], np.ndarray]


@runtime_checkable
class Perception(Protocol):
    """Turns a camera frame and referring phrases into saliency maps."""

    name: str

    def reset(self) -> None:
        """Forget per-attempt state (tracks, caches tied to a scene)."""
        ...

    def saliency(self, image: np.ndarray, prompts: Sequence[str]) -> np.ndarray:
        """Saliency maps for `prompts` on `image`.

        Args:
            image: (H, W, 3) uint8 RGB camera frame.
            prompts: K referring phrases.

        Returns:
            (K, H, W) float32 maps in [0, 1]; an all-zero map means "not seen".
        """
        ...


def check_prompts(prompts: Sequence[str]) -> list[str]:
    """Refuse an empty prompt list or blank prompts with a message that says what to pass."""
    if isinstance(prompts, str):
        prompts = [prompts]
    prompts = list(prompts)
    if not prompts:
        raise ValueError("no prompts given: pass at least one referring phrase, e.g. 'the lemon'")
    for p in prompts:
        if not isinstance(p, str) or not p.strip():
            raise ValueError(f"empty or blank prompt {p!r}: every prompt must name something, e.g. 'the lemon'")
    return prompts
