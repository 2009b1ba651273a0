"""langservo.evaluation: PhraseCut-protocol IoU and saliency metrics, runners, the paper's table layouts.

The names load on first access (see `langservo.lazy`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "ReferringIoU": "metrics", "SaliencyMetrics": "metrics", "intersection_union": "metrics",
    "EvalReport": "runner", "evaluate_dataset": "runner", "evaluate_iou": "runner", "evaluate_saliency": "runner",
    "predictor_fn": "runner", "format_table": "tables",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from .metrics import ReferringIoU, SaliencyMetrics, intersection_union
    from .runner import EvalReport, evaluate_dataset, evaluate_iou, evaluate_saliency, predictor_fn
    from .tables import format_table

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
