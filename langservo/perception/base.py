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


def check_prompts(prompts: str | Sequence[str]) -> list[str]:
    """The prompts as a list (a single string counts as one), as given; an empty list, a prompt that is
    not a string or a blank one is refused with a message that says what to pass."""
    if isinstance(prompts, str):
        prompts = [prompts]
    prompts = list(prompts)
    if not prompts:
        raise ValueError("no prompts given: pass at least one referring phrase, e.g. ['the lemon']")
    for i, p in enumerate(prompts):
        if not isinstance(p, str):
            raise TypeError(f"prompt {i} is {type(p).__name__}, not a string: pass phrases such as 'the lemon'")
        if not p.strip():
            raise ValueError(f"prompt {i} is empty or whitespace: every prompt must name something, e.g. 'the lemon'")
    return prompts
