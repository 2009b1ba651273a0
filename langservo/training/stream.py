"""A deterministic, resumable stream of training samples shared out over processes.

The global stream is the concatenation of per-epoch permutations of the dataset (epoch e is shuffled by
``seed`` and ``e``); global sample j goes to rank ``j % world_size``. After ``s`` optimizer steps of
``batch_size`` samples the position is exactly ``s * batch_size``, so resuming needs only the step count.
Each sample's augmentation is drawn from a generator seeded by (seed, epoch, index): the same sample gets
the same augmentation whichever worker loads it, and a resumed run sees the very same data.

With several prompts per image (``GroupedTrainingView``) the stream runs over images instead of tasks:
each key brings one image with up to P of its tasks, augmented alike, so that the model encodes the image
once for all of them (CLIPSeg-style batches: much of a training step's compute is per image, so
several phrases per image train faster per phrase, `bench/train.py`; and tasks
that share an image, like "the mug" and "the handle of the mug", are seen side by side).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from torch.utils.data import Dataset

from langservo.data.base import ReferringDataset
from langservo.data.transforms import ReferringTransform


def epoch_permutation(length: int, seed: int, epoch: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch, 0x5EED]).permutation(length)


class SampleStream:
    """Iterable of micro-batches of keys ``(epoch, index)`` for one rank, from global position ``start``."""

    def __init__(self, length: int, micro_batch: int, seed: int, start: int = 0, rank: int = 0,
                 world_size: int = 1) -> None:
        if length < 1:
            raise ValueError("cannot train on an empty dataset")
        self.length, self.micro_batch, self.seed = length, micro_batch, seed
        self.start, self.rank, self.world_size = start, rank, world_size

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        j = self.start + self.rank  # global position of this rank's next sample
        epoch, perm = -1, np.empty(0, dtype=np.int64)
        batch: list[tuple[int, int]] = []
        while True:
            e, i = divmod(j, self.length)
            if e != epoch:
                epoch, perm = e, epoch_permutation(self.length, self.seed, e)
            batch.append((e, int(perm[i])))
            j += self.world_size
            if len(batch) == self.micro_batch:
                yield batch
                batch = []


class TrainingView(Dataset):
    """``view[(epoch, index)]`` -> transformed sample, with randomness from (seed, epoch, index)."""

    def __init__(self, dataset: ReferringDataset, transform: ReferringTransform, seed: int) -> None:
        self.dataset, self.transform, self.seed = dataset, transform, seed

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]) -> dict:
        epoch, index = key
        rng = np.random.default_rng([self.seed, epoch, index])
        return self.transform(self.dataset.sample(index, rng), rng)


class GroupedTrainingView(Dataset):
    """``view[(epoch, g)]`` -> ``ReferringTransform.group`` output for image ``g`` of ``groups`` (task
    indices per image): up to ``prompts_per_image`` of its tasks, a random subset drawn from (seed, epoch, g)
    when it has more, each task sampled (phrasing, negative swap) from the same generator."""

    def __init__(self, dataset: ReferringDataset, groups: list[list[int]], transform: ReferringTransform,
                 seed: int, prompts_per_image: int) -> None:
        if prompts_per_image < 1:
            raise ValueError(f"prompts_per_image must be >= 1, got {prompts_per_image}")
        if not groups or not all(groups):
            raise ValueError("every image group needs at least one task")
        self.dataset, self.groups, self.transform = dataset, groups, transform
        self.seed, self.prompts_per_image = seed, prompts_per_image

    def __len__(self) -> int:
        return len(self.groups)

    def __getitem__(self, key: tuple[int, int]) -> dict:
        epoch, g = key
        rng = np.random.default_rng([self.seed, epoch, g])
        tasks = self.groups[g]
        if len(tasks) > self.prompts_per_image:
            tasks = [tasks[int(i)] for i in rng.choice(len(tasks), self.prompts_per_image, replace=False)]
        return self.transform.group([self.dataset.sample(i, rng) for i in tasks], rng)
