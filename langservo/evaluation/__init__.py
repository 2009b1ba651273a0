"""langservo.evaluation: PhraseCut-protocol IoU and saliency metrics, runners, the paper's table layouts."""

from langservo.evaluation.metrics import ReferringIoU, SaliencyMetrics, intersection_union
from langservo.evaluation.runner import EvalReport, evaluate_dataset, evaluate_iou, evaluate_saliency, predictor_fn
from langservo.evaluation.tables import format_table

__all__ = ["EvalReport", "ReferringIoU", "SaliencyMetrics", "evaluate_dataset", "evaluate_iou", "evaluate_saliency",
           "format_table", "intersection_union", "predictor_fn"]
