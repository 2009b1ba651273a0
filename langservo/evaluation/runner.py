"""Evaluation runners: a model (through its predictor) over a dataset -> the paper's metrics.

Each image is encoded once for all of its tasks (the predictor batches the prompts), and scores are
computed at the ground truth's resolution (the predictor returns maps at the input image size).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from langservo.data.base import ReferringDataset
from langservo.evaluation.metrics import ReferringIoU, SaliencyMetrics

# (image (H, W, 3) uint8, prompts) -> (K, H, W) float32 in [0, 1]
PredictFn = Callable[[np.ndarray, Sequence[str]], np.ndarray]

# Which metric family each dataset is reported with in the paper.
DATASET_PROTOCOL: dict[str, str] = {"phrasecut": "iou", "sim": "iou", "umd": "saliency", "dis5k": "saliency",
                                    "coco": "iou", "labelme": "iou"}


@dataclass
class EvalReport:
    dataset: str
    split: str
    metrics: dict[str, Any]
    model: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"dataset": self.dataset, "split": self.split, "model": self.model, "metrics": self.metrics,
                **self.extra}


def _groups(dataset: ReferringDataset, limit: int | None) -> list[list[int]]:
    groups = dataset.image_groups()
    if limit is not None:
        out, n = [], 0
        for g in groups:
            if n >= limit:
                break
            out.append(g[: limit - n])
            n += len(out[-1])
        groups = out
    return groups


def evaluate_iou(predict: PredictFn, dataset: ReferringDataset, threshold: float = 0.5, limit: int | None = None,
                 progress: bool = False) -> dict[str, Any]:
    """PhraseCut protocol (mIoU over tasks, cIoU) with per-kind breakdown; ``limit`` caps the task count."""
    acc = ReferringIoU(threshold=threshold)
    groups = _groups(dataset, limit)
    from tqdm import tqdm

    for group in tqdm(groups, desc=f"eval {dataset.name}", unit="img", disable=not progress):
        samples = [dataset.sample(i) for i in group]
        probs = predict(samples[0].image, [s.phrase for s in samples])
        for s, p in zip(samples, probs):
            acc.add(p, s.mask, kind=s.kind, parent=s.meta.get("parent_mask"))
    return acc.results()


def evaluate_saliency(predict: PredictFn, dataset: ReferringDataset, hce: bool = False, limit: int | None = None,
                      progress: bool = False) -> dict[str, Any]:
    """MAE, S-measure, weighted F, max F, max E (and HCE) over every task."""
    acc = SaliencyMetrics(hce=hce)
    from tqdm import tqdm

    for group in tqdm(_groups(dataset, limit), desc=f"eval {dataset.name}", unit="img", disable=not progress):
        samples = [dataset.sample(i) for i in group]
        probs = predict(samples[0].image, [s.phrase for s in samples])
        for s, p in zip(samples, probs):
            acc.add(p, s.mask)
    return acc.results()


def predictor_fn(model: Any, device: str = "cpu", bf16: bool = True, keep_weights: bool = False) -> PredictFn:
    """Wrap a CLIPU2Net in the project's SegmentationPredictor.

    keep_weights: leave the model's weights untouched (the predictor otherwise stores a frozen backbone in
    bf16 in place); set it when the model is saved or trained further afterwards.
    """
    import torch

    from langservo.segmentation import SegmentationPredictor

    predictor = SegmentationPredictor(model, device=device, dtype=torch.bfloat16 if bf16 else None,
                                      cast_backbone=not keep_weights)
    return lambda image, prompts: predictor.predict(image, list(prompts))


def evaluate_dataset(predict: PredictFn, dataset_name: str, dataset: ReferringDataset, split: str,
                     threshold: float = 0.5, limit: int | None = None, progress: bool = False,
                     model_name: str = "") -> EvalReport:
    """The paper's protocol for ``dataset_name``: IoU for phrasecut/sim/coco/labelme, saliency metrics for umd/dis5k."""
    protocol = DATASET_PROTOCOL.get(dataset_name)
    if protocol is None:
        raise ValueError(f"no evaluation protocol for dataset {dataset_name!r}; known: {sorted(DATASET_PROTOCOL)}")
    if protocol == "iou":
        metrics = evaluate_iou(predict, dataset, threshold, limit, progress)
    else:
        metrics = evaluate_saliency(predict, dataset, hce=dataset_name == "dis5k", limit=limit, progress=progress)
    fingerprint = dataset.fingerprint()
    extra = {"data_sha256": fingerprint} if fingerprint is not None else {}
    return EvalReport(dataset=dataset_name, split=split, metrics=metrics, model=model_name, extra=extra)
