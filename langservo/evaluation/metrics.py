"""Metrics of the paper's segmentation tables.

- PhraseCut protocol (Wu et al.): per task IoU of the thresholded prediction; mIoU = mean over tasks,
  cIoU = sum of intersections / sum of unions over all tasks.
- Saliency metrics through ``py_sod_metrics`` (pysodmetrics): MAE, S-measure, weighted F-measure, max
  F-measure, max E-measure and HCE (human correction efforts; DIS5K).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np


def intersection_union(pred: np.ndarray, gt: np.ndarray) -> tuple[int, int]:
    """Pixel counts |pred & gt|, |pred | gt| of two (H, W) bool masks."""
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    return int(np.logical_and(pred, gt).sum()), int(np.logical_or(pred, gt).sum())


@dataclass
class ReferringIoU:
    """Accumulates per-task IoU at ``threshold``; tasks may carry a kind (object/part/...) for breakdowns.

    Negative tasks (empty ground truth) are not part of mIoU/cIoU; they are scored by the fraction of the
    image the model marks (``negative_fp``, lower is better). Part tasks that know their whole object
    (``parent``) also record how much of the prediction spills onto the rest of the object (``part_leak``)
    and the IoU of the prediction with the whole object (``part_object_iou``): a model that cannot keep
    parts apart from objects scores high on both.
    """

    threshold: float = 0.5
    ious: list[float] = field(default_factory=list)
    inter: int = 0
    union: int = 0
    by_kind: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    kind_iu: dict[str, list[int]] = field(default_factory=lambda: defaultdict(lambda: [0, 0]))
    negative_fp: list[float] = field(default_factory=list)
    part_leak: list[float] = field(default_factory=list)
    part_object_iou: list[float] = field(default_factory=list)

    def add(self, prob: np.ndarray, gt: np.ndarray, kind: str = "all",
            parent: np.ndarray | None = None) -> float | None:
        """Score one task: prob (H, W) in [0, 1], gt (H, W) bool. Returns its IoU (None for a negative)."""
        pred = prob >= self.threshold
        gt = gt.astype(bool)
        if not gt.any():
            self.negative_fp.append(float(pred.mean()))
            return None
        i, u = intersection_union(pred, gt)
        iou = i / u if u else 1.0
        self.ious.append(iou)
        self.inter += i
        self.union += u
        self.by_kind[kind].append(iou)
        self.kind_iu[kind][0] += i
        self.kind_iu[kind][1] += u
        if parent is not None:
            rest = np.logical_and(parent.astype(bool), ~gt)
            n = int(pred.sum())
            self.part_leak.append(float(np.logical_and(pred, rest).sum()) / n if n else 0.0)
            pi, pu = intersection_union(pred, parent.astype(bool))
            self.part_object_iou.append(pi / pu if pu else 0.0)
        return iou

    def results(self) -> dict[str, float | int]:
        out: dict[str, float | int] = {
            "miou": float(np.mean(self.ious)) if self.ious else 0.0,
            "ciou": self.inter / self.union if self.union else 0.0,
            "tasks": len(self.ious),
        }
        for kind, vals in sorted(self.by_kind.items()):
            if len(self.by_kind) > 1 or kind != "all":
                i, u = self.kind_iu[kind]
                out[f"miou_{kind}"] = float(np.mean(vals))
                out[f"ciou_{kind}"] = i / u if u else 0.0
                out[f"tasks_{kind}"] = len(vals)
        if self.negative_fp:
            out["negative_fp"] = float(np.mean(self.negative_fp))
            out["negative_tasks"] = len(self.negative_fp)
        if self.part_leak:
            out["part_leak"] = float(np.mean(self.part_leak))
            out["part_object_iou"] = float(np.mean(self.part_object_iou))
        return out


class SaliencyMetrics:
    """MAE, S-measure, weighted F, max F (beta^2 = 0.3), max E and (optionally) HCE via py_sod_metrics.

    Inputs per task: prob (H, W) float in [0, 1], gt (H, W) bool, at the ground truth's resolution.
    HCE (py_sod_metrics' HumanCorrectionEffortMeasure; it skeletonises the ground truth itself) is slow on
    large images, so it is computed only when ``hce=True`` (DIS5K).
    """

    def __init__(self, hce: bool = False) -> None:
        import py_sod_metrics as sod

        self._mae = sod.MAE()
        self._sm = sod.Smeasure()
        self._wfm = sod.WeightedFmeasure()
        self._em = sod.Emeasure()
        self._fm = sod.FmeasureV2(metric_handlers={
            "fm": sod.FmeasureHandler(with_dynamic=True, with_adaptive=False, beta=0.3)})
        self._hce = sod.HumanCorrectionEffortMeasure() if hce else None
        self.count = 0

    def add(self, prob: np.ndarray, gt: np.ndarray) -> None:
        if prob.shape != gt.shape:
            raise ValueError(f"prediction {prob.shape} and ground truth {gt.shape} differ in shape")
        pred = np.clip(np.rint(prob.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
        g = gt.astype(np.uint8) * 255
        for m in (self._mae, self._sm, self._wfm, self._em, self._fm):
            m.step(pred=pred, gt=g)
        if self._hce is not None:
            self._hce.step(pred=pred, gt=g)
        self.count += 1

    def results(self) -> dict[str, float | int]:
        if self.count == 0:
            raise ValueError("no samples were scored")
        out: dict[str, float | int] = {
            "mae": float(self._mae.get_results()["mae"]),
            "s_measure": float(self._sm.get_results()["sm"]),
            "weighted_f": float(self._wfm.get_results()["wfm"]),
            "max_f": float(np.max(self._fm.get_results()["fm"]["dynamic"])),
            "max_e": float(np.max(self._em.get_results()["em"]["curve"])),
            "count": self.count,
        }
        if self._hce is not None:
            out["hce"] = float(self._hce.get_results()["hce"])
        return out
