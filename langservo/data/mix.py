"""The paper's "Mix": several referring datasets trained as one."""

from __future__ import annotations

import bisect
import hashlib
from collections.abc import Sequence

import numpy as np

from langservo.data.base import ReferringDataset, check_index
from langservo.data.sample import ReferringSample


class MixDataset(ReferringDataset):
    """Concatenation; image keys and task ids are prefixed with the part's name so they stay unique."""

    name = "mix"

    def __init__(self, parts: Sequence[ReferringDataset]) -> None:
        if not parts:
            raise ValueError("MixDataset needs at least one dataset")
        self.parts = list(parts)
        self._ends = list(np.cumsum([len(p) for p in self.parts]))
        self._vocab = sorted({v for p in self.parts for v in p.vocabulary()})

    def __len__(self) -> int:
        return int(self._ends[-1])

    def _locate(self, index: int) -> tuple[int, int]:
        index = check_index(index, len(self), self.name)
        k = bisect.bisect_right(self._ends, index)
        start = 0 if k == 0 else int(self._ends[k - 1])
        return k, index - start

    def image_key(self, index: int) -> str:
        k, i = self._locate(index)
        return f"{k}:{self.parts[k].image_key(i)}"

    def positive_phrases(self, index: int) -> frozenset[str]:
        k, i = self._locate(index)
        return self.parts[k].positive_phrases(i)

    def vocabulary(self) -> Sequence[str]:
        return self._vocab

    def fingerprint(self) -> str | None:
        """SHA-256 of the parts' fingerprints in order; None if any part has none."""
        prints = [p.fingerprint() for p in self.parts]
        if any(fp is None for fp in prints):
            return None
        return hashlib.sha256("\n".join(prints).encode()).hexdigest()

    def sample(self, index: int, rng: np.random.Generator | None = None) -> ReferringSample:
        k, i = self._locate(index)
        s = self.parts[k].sample(i, rng)
        s.task_id = f"{self.parts[k].name}:{s.task_id}"
        s.image_id = f"{self.parts[k].name}:{s.image_id}"
        return s
