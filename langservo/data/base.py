"""What every referring dataset provides, and the negatives wrapper built on it."""

from __future__ import annotations

import abc
from collections import defaultdict
from collections.abc import Sequence

import numpy as np
from torch.utils.data import Dataset

from langservo.data.sample import ReferringSample


class ReferringDataset(Dataset, abc.ABC):
    """A map-style dataset of :class:`ReferringSample`.

    ``sample(i, rng)`` is the one method to implement; ``rng`` (a numpy Generator) drives any random choice
    (e.g. which of several phrasings to use) so that training can be replayed exactly from a seed.
    ``rng=None`` means "the canonical choice" (evaluation).
    """

    name: str = "referring"

    @abc.abstractmethod
    def __len__(self) -> int: ...

    @abc.abstractmethod
    def sample(self, index: int, rng: np.random.Generator | None = None) -> ReferringSample: ...

    @abc.abstractmethod
    def image_key(self, index: int) -> str:
        """Identifier of the image behind task ``index`` (cheap: no image is read)."""

    @abc.abstractmethod
    def positive_phrases(self, index: int) -> frozenset[str]:
        """Every phrase that refers to something in the image of task ``index`` (for negatives)."""

    @abc.abstractmethod
    def vocabulary(self) -> Sequence[str]:
        """Phrases a negative may be drawn from."""

    def __getitem__(self, index: int) -> ReferringSample:
        return self.sample(index, None)

    def fingerprint(self) -> str | None:
        """SHA-256 (hex) of the content this dataset's tasks are read from, or None where that would mean
        hashing a whole image collection. Reported beside evaluation numbers, so that numbers computed on
        regenerated data (another generator version) are not taken for comparable ones."""
        return None

    def image_groups(self) -> list[list[int]]:
        """Task indices grouped by image, in first-seen order (evaluation encodes each image once)."""
        groups: dict[str, list[int]] = defaultdict(list)
        for i in range(len(self)):
            groups[self.image_key(i)].append(i)
        return list(groups.values())


def check_index(index: int, length: int, name: str) -> int:
    """Normalise a possibly negative index; raise IndexError with the dataset's name when out of range."""
    if index < 0:
        index += length
    if not 0 <= index < length:
        raise IndexError(f"{name}: index {index} out of range for {length} tasks")
    return index


class WithNegatives(ReferringDataset):
    """CLIPSeg-style negatives: with probability ``p`` a task's phrase is swapped for a phrase that refers to
    nothing in its image and the target mask becomes empty.

    The draw happens only when an ``rng`` is given (training); evaluation (``rng=None``) sees the base tasks.
    """

    def __init__(self, base: ReferringDataset, p: float) -> None:
        if not 0.0 <= p < 1.0:
            raise ValueError(f"negative probability must be in [0, 1), got {p}")
        self.base = base
        self.p = p
        self.name = base.name
        self._vocab = list(dict.fromkeys(base.vocabulary()))

    def __len__(self) -> int:
        return len(self.base)

    def image_key(self, index: int) -> str:
        return self.base.image_key(index)

    def positive_phrases(self, index: int) -> frozenset[str]:
        return self.base.positive_phrases(index)

    def vocabulary(self) -> Sequence[str]:
        return self._vocab

    def fingerprint(self) -> str | None:
        return self.base.fingerprint()

    def sample(self, index: int, rng: np.random.Generator | None = None) -> ReferringSample:
        s = self.base.sample(index, rng)
        if rng is None or self.p == 0.0 or rng.random() >= self.p:
            return s
        banned = self.base.positive_phrases(index)
        # A few tries are enough: the vocabulary is much larger than one image's phrases.
        for _ in range(16):
            phrase = self._vocab[int(rng.integers(len(self._vocab)))]
            if phrase not in banned:
                return ReferringSample(
                    image=s.image, mask=np.zeros_like(s.mask), phrase=phrase, task_id=f"{s.task_id}/neg",
                    image_id=s.image_id, kind="negative", negative=True, meta=dict(s.meta, source_phrase=s.phrase),
                )
        return s
