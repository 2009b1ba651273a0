"""Prompt templates (CLIPSeg-style) and the affordance phrasings of UMD+GT.

Templates wrap a bare phrase ("red car") into a sentence ("a photo of a red car."); training draws one at
random so the model does not depend on one wording, evaluation uses the phrase as is.
"""

from __future__ import annotations

import numpy as np

# A short list in the spirit of CLIPSeg's training templates.
PHRASE_TEMPLATES: tuple[str, ...] = (
    "{}",
    "{}",
    "a photo of {}.",
    "a photo of the {}.",
    "an image of {}.",
    "{} in the image.",
    "the {}.",
)

# UMD part-affordance label ids (label files use 0 for background).
UMD_AFFORDANCES: dict[int, str] = {
    1: "grasp",
    2: "cut",
    3: "scoop",
    4: "contain",
    5: "pound",
    6: "support",
    7: "wrap-grasp",
}

# Affordance-enriched phrasings; the first of each list is the canonical (evaluation) prompt.
AFFORDANCE_PROMPTS: dict[str, tuple[str, ...]] = {
    "grasp": ("the handle of the {obj}", "the part of the {obj} to grasp", "where to hold the {obj}"),
    "cut": ("the blade of the {obj}", "the part of the {obj} that cuts"),
    "scoop": ("the part of the {obj} that scoops", "the scoop of the {obj}"),
    "contain": ("the part of the {obj} that contains", "the inside of the {obj}"),
    "pound": ("the head of the {obj}", "the part of the {obj} that pounds"),
    "support": ("the part of the {obj} that supports", "the flat part of the {obj}"),
    "wrap-grasp": ("the body of the {obj}", "the part of the {obj} to wrap the hand around"),
}

OBJECT_PROMPTS: tuple[str, ...] = ("the {obj}", "a {obj}", "the whole {obj}")


def apply_template(phrase: str, rng: np.random.Generator | None) -> str:
    """A random template around ``phrase`` (``rng=None``: the phrase unchanged)."""
    if rng is None:
        return phrase
    t = PHRASE_TEMPLATES[int(rng.integers(len(PHRASE_TEMPLATES)))]
    if t.startswith("the ") and phrase.lower().startswith(("the ", "a ", "an ")):
        t = "{}"
    return t.format(phrase)


def affordance_prompt(affordance: str, obj: str, rng: np.random.Generator | None = None) -> str:
    """The phrase for one affordance region of ``obj`` (canonical when ``rng`` is None)."""
    if affordance not in AFFORDANCE_PROMPTS:
        raise ValueError(f"unknown affordance {affordance!r}; known: {sorted(AFFORDANCE_PROMPTS)}")
    options = AFFORDANCE_PROMPTS[affordance]
    choice = options[0] if rng is None else options[int(rng.integers(len(options)))]
    return choice.format(obj=obj)


def object_prompt(obj: str, rng: np.random.Generator | None = None) -> str:
    """The object-oriented phrase for ``obj`` (canonical when ``rng`` is None)."""
    choice = OBJECT_PROMPTS[0] if rng is None else OBJECT_PROMPTS[int(rng.integers(len(OBJECT_PROMPTS)))]
    return choice.format(obj=obj)
