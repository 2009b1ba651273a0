"""COCO instance annotations (``instances.json``) of your own photos as referring tasks.

Layout::

    ROOT/<file_name>                 the images ("images"[].file_name is relative to ROOT)
    ANNOTATIONS (instances.json)     "images", "annotations", "categories" as COCO writes them

Masks: ``segmentation`` as polygons (``[[x1, y1, x2, y2, ...], ...]``, pixel coordinates) or RLE (compressed
or uncompressed, ``size`` = [height, width]), decoded with ``pycocotools``. Two optional annotation keys:
``"phrases"``: the instance's own phrases; ``"parent"``: the ``id`` of the annotation of the whole object
this one is a part of (the handle of the mug). Phrase rules, negatives and splits: see
:mod:`langservo.data.labelled`. ``annotations`` may hold ``{split}`` (``instances_{split}.json``): then each
split reads its own file, whole. Every label is checked when the dataset is opened; a bad one raises
:class:`LabelError` naming the file and the annotation.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from langservo.data.labelled import (Instance, LabelError, LabelledDataset, LabelledImage, PhraseBook,
                                     check_parents, check_phrases, select_split)

# Polygon points may sit this far outside the image (labelling tools round to the pixel edge and beyond).
EDGE_TOLERANCE_PX = 1.0


def polygon_rle(polygons: Any, height: int, width: int, where: str) -> dict[str, Any]:
    """COCO polygons -> one RLE; points outside the image (beyond EDGE_TOLERANCE_PX) are an error."""
    from pycocotools import mask as mask_utils

    if not isinstance(polygons, list) or not polygons:
        raise LabelError(f"{where}: 'segmentation' must be a non-empty list of polygons or an RLE dict")
    for k, poly in enumerate(polygons):
        if not isinstance(poly, list) or len(poly) < 6 or len(poly) % 2:
            raise LabelError(f"{where}: polygon {k} must be a flat list [x1, y1, x2, y2, ...] of at least 3 points")
        for x, y in zip(poly[0::2], poly[1::2]):
            if not (-EDGE_TOLERANCE_PX <= x <= width + EDGE_TOLERANCE_PX
                    and -EDGE_TOLERANCE_PX <= y <= height + EDGE_TOLERANCE_PX):
                raise LabelError(f"{where}: polygon {k} has the point ({x}, {y}) outside the {width}x{height} "
                                 "image (width x height)")
    return mask_utils.merge(mask_utils.frPyObjects([[float(v) for v in p] for p in polygons], height, width))


def segmentation_rle(seg: Any, height: int, width: int, where: str) -> dict[str, Any]:
    """Any COCO segmentation (polygons, compressed or uncompressed RLE) -> a compressed RLE, not empty."""
    from pycocotools import mask as mask_utils

    if isinstance(seg, dict):
        size = seg.get("size")
        if "counts" not in seg or not isinstance(size, list) or [int(s) for s in size] != [height, width]:
            raise LabelError(f"{where}: RLE 'size' {size} is not the image's [height, width] [{height}, {width}]"
                             if "counts" in seg else f"{where}: RLE without 'counts'")
        if isinstance(seg["counts"], list):
            rle = mask_utils.frPyObjects(seg, height, width)
        else:
            counts = seg["counts"].encode() if isinstance(seg["counts"], str) else seg["counts"]
            rle = {"size": [height, width], "counts": counts}
    else:
        rle = polygon_rle(seg, height, width, where)
    try:
        area = int(mask_utils.area(rle))
    except (ValueError, TypeError) as exc:
        raise LabelError(f"{where}: cannot decode the RLE: {exc}") from exc
    if area == 0:
        raise LabelError(f"{where}: the mask is empty (no pixel inside the image); fix or delete the annotation")
    return rle


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"COCO: annotation file {path} not found")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise LabelError(f"{path}: not JSON: {exc}") from exc
    missing = [k for k in ("images", "annotations", "categories") if not isinstance(data.get(k), list)]
    if missing:
        raise LabelError(f"{path}: no {missing} list(s); a COCO instances file has images, annotations, categories")
    return data


class COCODataset(LabelledDataset):
    """Referring tasks of a COCO instances file; ``split`` in all / train / test (or any, with ``{split}``)."""

    name = "coco"

    def __init__(self, root: str | Path, split: str = "all", annotations: str | None = None,
                 phrases: str | None = None, negatives: int = 0, templates: bool = True,
                 test_every: int = 5) -> None:
        self.root = Path(root)
        if annotations is None:
            raise ValueError("COCO: give the annotation file (options: {annotations: instances.json}, "
                             "or --annotations FILE)")
        whole = "{split}" in annotations
        path = Path(annotations.replace("{split}", split))
        data = _read(path)
        categories = {}
        for c in data["categories"]:
            if "id" not in c or not isinstance(c.get("name"), str):
                raise LabelError(f"{path}: category {c} needs an 'id' and a 'name'")
            categories[c["id"]] = c["name"]
        images = self._images(path, data)
        names = {i: im["file_name"] for i, im in images.items()}
        picked = set(names.values()) if whole else select_split(list(names.values()), split, test_every)
        chosen = {i for i, n in names.items() if n in picked}
        by_image: dict[Any, list[dict[str, Any]]] = {}
        for ann in data["annotations"]:
            where = f"annotation {ann.get('id')}"
            if ann.get("image_id") not in images:
                raise LabelError(f"{path}: {where}: image_id {ann.get('image_id')!r} is not in 'images'")
            if ann.get("category_id") not in categories:
                raise LabelError(f"{path}: {where}: unknown category id {ann.get('category_id')!r}; "
                                 f"'categories' has ids {sorted(categories)}")
            by_image.setdefault(ann["image_id"], []).append(ann)
        labelled = [self._image(path, images[i], anns, categories) for i, anns in by_image.items()
                    if i in chosen]
        labelled.sort(key=lambda im: im.image_id)
        if not labelled:
            raise ValueError(f"COCO: {path} has no annotated image in split {split!r}")
        book = PhraseBook.from_file(phrases, list(categories.values()))
        files = [path] + ([Path(phrases)] if phrases else [])
        super().__init__(labelled, book, list(categories.values()), files, negatives, templates)

    @staticmethod
    def _images(path: Path, data: dict[str, Any]) -> dict[Any, dict[str, Any]]:
        out: dict[Any, dict[str, Any]] = {}
        for im in data["images"]:
            sizes_ok = all(isinstance(im.get(k), int) for k in ("height", "width"))
            if not isinstance(im.get("file_name"), str) or not sizes_ok:
                raise LabelError(f"{path}: image {im.get('id')!r} needs 'file_name', 'height' and 'width'")
            out[im.get("id")] = im
        return out

    def _image(self, path: Path, im: dict[str, Any], anns: list[dict[str, Any]],
               categories: dict[Any, str]) -> LabelledImage:
        h, w = im["height"], im["width"]
        file = self.root / im["file_name"]
        if not file.is_file():
            raise LabelError(f"{path}: image {im['id']!r}: the image file {file} is missing "
                             f"(file_name {im['file_name']!r} under --root {self.root})")
        index = {ann.get("id"): k for k, ann in enumerate(anns)}
        instances = []
        for ann in anns:
            where = f"annotation {ann.get('id')} (image {im['file_name']!r})"
            if "segmentation" not in ann:
                raise LabelError(f"{path}: {where}: no 'segmentation' (boxes alone give no mask)")
            parent = ann.get("parent")
            if parent is not None and parent not in index:
                raise LabelError(f"{path}: {where}: parent {parent!r} is not an annotation of the same image")
            own = check_phrases(ann["phrases"], f"{path}: {where}") if "phrases" in ann else ()
            instances.append(Instance(where, categories[ann["category_id"]],
                                      segmentation_rle(ann["segmentation"], h, w, f"{path}: {where}"),
                                      None if parent is None else index[parent], own))
        check_parents(instances, path)
        return LabelledImage(str(im["file_name"]), file, h, w, tuple(instances), path)
