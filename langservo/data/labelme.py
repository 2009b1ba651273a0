"""Labelme JSON folders (https://github.com/wkentaro/labelme) of your own photos as referring tasks.

Layout: ``ROOT/**/*.json``, one Labelme file per photo, its ``imagePath`` relative to the JSON file (or the
photo embedded as ``imageData``). Shapes ``polygon``, ``rectangle``, ``circle`` and ``mask`` are rasterised
as Labelme itself does (PIL, outline included); ``point`` / ``line`` / ``linestrip`` have no area and are an
error. The shape's ``label`` is its category. Shapes with the same label and ``group_id`` are one instance
(Labelme's convention); without a ``group_id`` each shape is its own instance. Two optional shape keys
(Labelme keeps keys it does not know): ``"phrases"``: the instance's own phrases; ``"parent"``: the label of
the whole object this shape is a part of; where several objects have that label, the part takes its
object's ``group_id``. ``labels``: Labelme's ``--labels`` file, whose categories give negatives even where no
photo shows them. Phrase rules, negatives and splits: see :mod:`langservo.data.labelled`.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from langservo.data.coco import EDGE_TOLERANCE_PX
from langservo.data.labelled import (Instance, LabelError, LabelledDataset, LabelledImage, PhraseBook,
                                     check_parents, check_phrases, select_split)

AREA_SHAPES: tuple[str, ...] = ("polygon", "rectangle", "circle", "mask")


def shape_mask(shape: dict[str, Any], height: int, width: int, where: str) -> np.ndarray:
    """(H, W) bool of one Labelme shape, rasterised as labelme.utils.shape_to_mask does."""
    import PIL.Image
    import PIL.ImageDraw

    kind = shape.get("shape_type") or "polygon"
    if kind not in AREA_SHAPES:
        raise LabelError(f"{where}: shape_type {kind!r} has no area; use one of {AREA_SHAPES}")
    pts = shape.get("points")
    need = 3 if kind == "polygon" else 2
    if not isinstance(pts, list) or len(pts) < need or not all(isinstance(p, list) and len(p) == 2 for p in pts):
        raise LabelError(f"{where}: a {kind} needs at least {need} [x, y] points, got {pts!r}")
    xy = [(float(x), float(y)) for x, y in pts]
    for x, y in xy if kind != "circle" else xy[:1]:  # a circle's second point only gives the radius
        if not (-EDGE_TOLERANCE_PX <= x <= width + EDGE_TOLERANCE_PX
                and -EDGE_TOLERANCE_PX <= y <= height + EDGE_TOLERANCE_PX):
            raise LabelError(f"{where}: the point ({x}, {y}) is outside the {width}x{height} image (width x height)")
    if kind == "mask":
        return _mask_shape(shape, xy, height, width, where)
    if kind == "polygon" and _polygon_area(xy) == 0.0:  # PIL would draw its outline: a line, not a region
        raise LabelError(f"{where}: the mask is empty (the polygon's points are on one line)")
    canvas = PIL.Image.fromarray(np.zeros((height, width), np.uint8))
    draw = PIL.ImageDraw.Draw(canvas)
    if kind == "polygon":
        draw.polygon(xy, outline=1, fill=1)
    elif kind == "rectangle":
        (x0, y0), (x1, y1) = xy[:2]
        draw.rectangle([min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)], outline=1, fill=1)
    else:
        (cx, cy), (px, py) = xy[:2]
        r = math.hypot(cx - px, cy - py)
        draw.ellipse([cx - r, cy - r, cx + r, cy + r], outline=1, fill=1)
    return np.asarray(canvas, bool)


def _polygon_area(xy: list[tuple[float, float]]) -> float:
    """Shoelace area (px^2)."""
    x, y = np.asarray(xy).T
    return float(abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))) / 2)


def _mask_shape(shape: dict[str, Any], xy: list[tuple[float, float]], height: int, width: int,
                where: str) -> np.ndarray:
    """A ``mask`` shape: a base64 PNG of the box between its two points."""
    import PIL.Image

    try:
        crop = np.asarray(PIL.Image.open(io.BytesIO(base64.b64decode(shape.get("mask") or ""))), bool)
    except (binascii.Error, OSError, ValueError) as exc:
        raise LabelError(f"{where}: its 'mask' is not a base64 PNG: {exc}") from exc
    (x0, y0), (x1, y1) = [(int(x), int(y)) for x, y in xy[:2]]
    out = np.zeros((height, width), bool)
    region = out[y0:y1 + 1, x0:x1 + 1]
    if crop.ndim != 2 or crop.shape != region.shape:
        raise LabelError(f"{where}: its mask is {crop.shape}, the box between its points is {region.shape}")
    region[...] = crop
    return out


def read_labels(path: str | None) -> list[str]:
    """The categories of Labelme's ``--labels`` file (one per line; ``__ignore__`` / ``_background_`` skipped),
    so that categories absent from every photo still give negatives."""
    if path is None:
        return []
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"Labelme: labels file {p} not found")
    return [ln.strip() for ln in p.read_text().splitlines()
            if ln.strip() and ln.strip() not in ("__ignore__", "_background_")]


def _encode(mask: np.ndarray) -> dict[str, Any]:
    from pycocotools import mask as mask_utils

    return mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))


class LabelmeDataset(LabelledDataset):
    """Referring tasks of a folder of Labelme files; ``split`` in all / train / test."""

    name = "labelme"

    def __init__(self, root: str | Path, split: str = "all", phrases: str | None = None, labels: str | None = None,
                 negatives: int = 0, templates: bool = True, test_every: int = 5) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"Labelme: folder {self.root} not found; --root must hold the *.json files")
        skip = {Path(f).resolve() for f in (phrases, labels) if f}
        files = [p for p in sorted(self.root.rglob("*.json")) if p.resolve() not in skip]
        if not files:
            raise ValueError(f"Labelme: no *.json files under {self.root}")
        picked = select_split([str(p.relative_to(self.root)) for p in files], split, test_every)
        images = [self._image(p) for p in files if str(p.relative_to(self.root)) in picked]
        images = [im for im in images if im.instances]
        if not images:
            raise ValueError(f"Labelme: no labelled shapes under {self.root} in split {split!r}")
        categories = sorted({inst.category for im in images for inst in im.instances} | set(read_labels(labels)))
        book = PhraseBook.from_file(phrases, categories)
        extra = [Path(f) for f in (phrases, labels) if f]
        super().__init__(images, book, categories, files + extra, negatives, templates)

    def _image(self, path: Path) -> LabelledImage:
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise LabelError(f"{path}: not JSON: {exc}") from exc
        if not isinstance(data, dict) or not isinstance(data.get("shapes"), list):
            raise LabelError(f"{path}: not a Labelme file (no 'shapes' list)")
        h, w = data.get("imageHeight"), data.get("imageWidth")
        if not isinstance(h, int) or not isinstance(w, int):
            raise LabelError(f"{path}: 'imageHeight' and 'imageWidth' must be integers, got {h!r}, {w!r}")
        image_path = path.parent / str(data.get("imagePath") or "")
        embedded = None
        if not (data.get("imagePath") and image_path.is_file()):
            if not data.get("imageData"):
                raise LabelError(f"{path}: the image file {image_path} is missing and no imageData is embedded")
            embedded = base64.b64decode(data["imageData"])
        instances = self._instances(path, data["shapes"], h, w)
        image_id = str(path.relative_to(self.root).with_suffix(""))
        return LabelledImage(image_id, None if embedded else image_path, h, w, tuple(instances), path, embedded)

    @staticmethod
    def _instances(path: Path, shapes: list[dict[str, Any]], h: int, w: int) -> list[Instance]:
        """Shapes grouped into instances (label, group_id), parents resolved to instance indices."""
        from pycocotools import mask as mask_utils

        groups: dict[Any, dict[str, Any]] = {}
        for k, shape in enumerate(shapes):
            label = shape.get("label")
            where = f"shape {k} ({label!r})"
            if not isinstance(label, str) or not label.strip():
                raise LabelError(f"{path}: shape {k}: no label")
            mask = shape_mask(shape, h, w, f"{path}: {where}")
            if not mask.any():
                raise LabelError(f"{path}: {where}: the mask is empty (no pixel inside the image)")
            gid = shape.get("group_id")
            key = (label, gid) if gid is not None else ("#", k)
            g = groups.setdefault(key, {"where": where, "label": label, "group_id": gid, "rles": [],
                                        "parent": None, "phrases": ()})
            g["rles"].append(_encode(mask))
            if "phrases" in shape:
                g["phrases"] = g["phrases"] + tuple(
                    p for p in check_phrases(shape["phrases"], f"{path}: {where}") if p not in g["phrases"])
            g["parent"] = shape.get("parent", g["parent"])
        order = list(groups.values())
        instances = []
        for g in order:
            parent = None if g["parent"] is None else _parent_index(path, g, order)
            instances.append(Instance(g["where"], g["label"], mask_utils.merge(g["rles"]), parent, g["phrases"]))
        check_parents(instances, path)
        return instances


def _parent_index(path: Path, part: dict[str, Any], groups: list[dict[str, Any]]) -> int:
    """The instance a part's ``parent`` label names (its ``group_id`` decides between several)."""
    name = part["parent"]
    found = [i for i, g in enumerate(groups) if g["label"] == name and g["parent"] is None and g is not part]
    if part["group_id"] is not None and len(found) > 1:
        found = [i for i in found if groups[i]["group_id"] == part["group_id"]]
    if len(found) != 1:
        why = "no whole object" if not found else f"{len(found)} objects"
        raise LabelError(f"{path}: {part['where']}: parent {name!r}: {why} with that label in this file"
                         + ("; give the part its object's group_id" if len(found) > 1 else ""))
    return found[0]
