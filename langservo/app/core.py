"""What the web page does, without the page: uploads, segmentation, features, constraints, plans.

Each function calls the API the CLI calls (`langservo segment`'s `load_segmenter`, the servo's
feature extraction and drawing, `langservo plan`'s `planner_from_args`), so the page shows what
the commands compute. Errors a person can fix are `AppError`s whose message the page shows.
"""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np

from langservo.geometry import ConstraintSpec, SaliencyFeatures, draw_constraints, gripper_features
from langservo.geometry.constraints import constraint_errors

MAX_UPLOAD_MB = 10
MAX_SIDE_PX = 4096
MAX_PHRASES = 6
BUILTIN = "built-in"
PAPER = "paper"
GRIPPER = "the gripper"


class AppError(ValueError):
    """Bad input from the page: the message says what was wrong and what to do."""


# --- uploads ---------------------------------------------------------------------------------
def read_image(path: str | Path | None, max_mb: float = MAX_UPLOAD_MB) -> np.ndarray:
    """An uploaded file -> (H, W, 3) uint8 RGB, refusing what is not an image or is too large."""
    from langservo.segmentation.predictor import load_rgb

    if path is None:
        raise AppError("no image: upload a PNG/JPEG file or pick a sample frame")
    p = Path(path)
    size_mb = p.stat().st_size / 2**20 if p.is_file() else 0.0
    if size_mb > max_mb:
        raise AppError(f"{p.name} is {size_mb:.1f} MB, more than the {max_mb:g} MB this page accepts: "
                       "upload a smaller image")
    _check_pixels(p)
    try:
        return load_rgb(p)
    except (ValueError, OSError) as exc:
        raise AppError(f"{p.name} is not an image this page can read ({exc})") from exc


def _check_pixels(path: Path) -> None:
    """Refuse huge images from their header, before decoding them."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            w, h = im.size
    except (UnidentifiedImageError, OSError) as exc:  # PIL's message names the server's path: not shown
        raise AppError(f"{path.name} is not an image this page can read: upload a PNG or JPEG file") from exc
    if max(w, h) > MAX_SIDE_PX:
        raise AppError(f"{path.name} is {w}x{h} px; this page takes images up to {MAX_SIDE_PX} px a side")


def parse_phrases(text: str | None) -> list[str]:
    """One referring phrase per line (or separated by ';'), blank ones dropped."""
    phrases = [p.strip() for p in re.split(r"[;\n]", text or "") if p.strip()]
    if not phrases:
        raise AppError("no phrase: type at least one referring expression, e.g. 'the lemon'")
    if len(phrases) > MAX_PHRASES:
        raise AppError(f"{len(phrases)} phrases; this page segments up to {MAX_PHRASES} at once")
    return phrases


# --- models ----------------------------------------------------------------------------------
def paper_model_present() -> bool:
    """Whether the paper's model files are in the weights cache (`langservo weights fetch paper`)."""
    from langservo.weights.registry import available

    return available(PAPER)


def model_choices() -> list[str]:
    """Names the model menu offers; a folder path may be typed in as well."""
    return [BUILTIN] + ([PAPER] if paper_model_present() else [])


def model_argument(choice: str | None) -> str | None:
    """The menu's choice as `load_model`'s argument: None for the built-in model, else the name/folder."""
    choice = (choice or "").strip()
    if not choice or choice == BUILTIN:
        return None
    if choice != PAPER and not Path(choice).is_dir():
        raise AppError(f"model {choice!r} is neither {BUILTIN!r}, {PAPER!r} nor a folder on the server; "
                       "give a CLIPU2Net checkpoint folder (config.json + model.safetensors)")
    return choice


_PREDICTORS: dict[str | None, Any] = {}
_PREDICTOR_LOCK = threading.Lock()


def predictor_for(choice: str | None) -> Any:
    """One `SegmentationPredictor` per model, shared by all sessions (weights only; results are not)."""
    from langservo.segmentation.commands import USER_ERRORS, load_segmenter

    key = model_argument(choice)
    with _PREDICTOR_LOCK:
        if key not in _PREDICTORS:
            try:
                _PREDICTORS[key] = load_segmenter(key)
            except USER_ERRORS as exc:
                raise AppError(f"cannot load model {choice or BUILTIN!r}: {exc}") from exc
        return _PREDICTORS[key]


def warm_up(choice: str | None = BUILTIN) -> None:
    """Load a model ahead of the first request; a model that does not load is reported when used."""
    try:
        predictor_for(choice)
    except AppError:
        pass


# --- segmentation and features -------------------------------------------------------------
@dataclass(frozen=True)
class Segmentation:
    """Saliency maps of phrases on one image and the servo's features of each."""

    rgb: np.ndarray
    phrases: list[str]
    maps: np.ndarray  # (K, H, W) float32 in [0, 1]
    features: list[SaliencyFeatures]
    threshold: float

    def mask(self, k: int) -> np.ndarray:
        return self.maps[k] >= self.threshold


def segment(rgb: np.ndarray, phrases: list[str], choice: str | None) -> Segmentation:
    """Saliency maps (the model's `predict`) and features as the servo extracts them."""
    from langservo.pipeline.runner import TaskRunConfig

    predictor = predictor_for(choice)
    with _PREDICTOR_LOCK:  # one forward pass at a time: the text cache is shared
        maps = predictor.predict(rgb, phrases)
    features = TaskRunConfig().features
    return Segmentation(rgb, phrases, maps, [features.extract(s) for s in maps], features.threshold)


def saliency_image(saliency: np.ndarray) -> np.ndarray:
    """(H, W) map in [0, 1] -> (H, W, 3) uint8 heat map."""
    grey = np.clip(saliency * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(grey, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)


def features_image(seg: Segmentation, k: int) -> np.ndarray:
    """The image with phrase k's mask tinted and its PCA point and principal line drawn."""
    return draw_constraints(seg.rgb, {"target": seg.features[k]}, [], masks={"target": seg.mask(k)})


def feature_summary(seg: Segmentation, k: int) -> str:
    f = seg.features[k]
    if f.lost:
        return f"{seg.phrases[k]!r}: target lost ({f.reason})"
    u, v = f.point
    return (f"{seg.phrases[k]!r}: point ({u:.1f}, {v:.1f}) px, line angle {np.degrees(f.angle):+.1f} deg, "
            f"area {f.area:.0f} px, elongation {f.elongation:.2f}, confidence {f.confidence:.2f}")


def constraint_image(seg: Segmentation, kind: str, first: str, second: str) -> tuple[np.ndarray, str]:
    """Draw constraint `kind` from `first` (a phrase or GRIPPER) to `second` (a phrase) as the servo
    videos do; returns the image and the error in words.

    With the gripper the phrase is the target (object-gripper interaction); between two phrases
    the first is the carried object and the second the target (object-object).
    """
    names = {p: k for k, p in enumerate(seg.phrases)}
    if second not in names:
        raise AppError(f"the constraint's target {second!r} is not one of the segmented phrases")
    if first != GRIPPER and first not in names:
        raise AppError(f"the constraint's source {first!r} is neither the gripper nor a segmented phrase")
    if first == second:
        raise AppError("a constraint needs two different things: pick another source or target")
    h, w = seg.rgb.shape[:2]
    source = "gripper" if first == GRIPPER else "carried"
    feats = {source: gripper_features(w, h) if first == GRIPPER else seg.features[names[first]],
             "target": seg.features[names[second]]}
    masks = {"target": seg.mask(names[second])}
    if first != GRIPPER:
        masks["carried"] = seg.mask(names[first])
    spec = ConstraintSpec(kind, source=source, target="target")  # type: ignore[arg-type]
    image = draw_constraints(seg.rgb, feats, [spec], masks=masks)
    error = constraint_errors([spec], feats)
    if error is None:
        return image, f"{kind}: no error value, a feature is lost"
    unit = "" if kind == "par" else " px"
    values = ", ".join(f"{x:+.2f}" for x in error.vector)
    return image, f"{kind} from {first!r} ({source}) to {second!r} (target): e = [{values}]{unit}"


def save_masks(seg: Segmentation, folder: Path) -> list[Path]:
    """Each phrase's thresholded mask as a 0/255 PNG in `folder`, named as `langservo segment` does."""
    from langservo.segmentation.commands import save_png_atomic, slug

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, phrase in enumerate(seg.phrases):
        path = folder / f"mask{k}_{slug(phrase)}.png"
        save_png_atomic(seg.mask(k).astype(np.uint8) * 255, path)
        paths.append(path)
    return paths


# --- plans -----------------------------------------------------------------------------------
def plan_instruction(text: str, planner: str = "rules", base_url: str = "", model: str = "",
                     api_key: str = "") -> Any:
    """`langservo plan TEXT [--planner llm ...]` as a `Plan`; AppError with the planner's message."""
    from langservo.planning.commands import PLAN_ERRORS, planner_from_args

    if not (text or "").strip():
        raise AppError("no instruction: type a task, e.g. 'put the lemon in the bowl'")
    args = SimpleNamespace(planner=planner, kinds=None, model=model or None, base_url=base_url or None,
                           api_key=api_key or None, timeout=60.0, max_retries=2, fallback=None, no_json_mode=False)
    try:
        return planner_from_args(args).plan(text.strip())
    except PLAN_ERRORS as exc:
        raise AppError(f"the {planner} planner cannot plan {text.strip()!r}: {exc}") from exc


def plan_summary(plan: Any) -> str:
    """Markdown lines: context, prompts, constraints per stage, primitive, who planned it."""
    stage = lambda specs: ", ".join(f"{c.kind} ({c.source} -> {c.target})" for c in specs) or "none"  # noqa: E731
    return "\n".join([
        f"- **context**: {plan.context} ({plan.interaction})",
        f"- **prompts**: target {plan.prompts.target!r}"
        + (f", carried {plan.prompts.carried!r}" if plan.prompts.carried else ""),
        f"- **grasp constraints**: {stage(plan.grasp_constraints)}",
        f"- **place constraints**: {stage(plan.place_constraints)}",
        f"- **primitive**: {plan.primitive}",
        f"- **planner**: {plan.origin}",
    ])
