"""The paper's table layouts (markdown) for one model's results."""

from __future__ import annotations

from typing import Any

# (column header, metrics key, format)
TABLE_COLUMNS: dict[str, list[tuple[str, str, str]]] = {
    # Table I, PhraseCut half
    "phrasecut": [("mIoU", "miou", "{:.3f}"), ("cIoU", "ciou", "{:.3f}")],
    # Table I, UMD+GT half
    "umd": [("MAE", "mae", "{:.3f}"), ("S_alpha", "s_measure", "{:.3f}"), ("wF_beta", "weighted_f", "{:.3f}"),
            ("F^m_beta", "max_f", "{:.3f}")],
    # Table II, DIS-TE (1-4)
    "dis5k": [("F^m_beta", "max_f", "{:.3f}"), ("F^w_beta", "weighted_f", "{:.3f}"), ("MAE", "mae", "{:.3f}"),
              ("S_alpha", "s_measure", "{:.3f}"), ("E^m_phi", "max_e", "{:.3f}"), ("HCE_gamma", "hce", "{:.0f}")],
    # The simulated test split: PhraseCut protocol plus the object / part breakdown.
    "sim": [("mIoU", "miou", "{:.3f}"), ("cIoU", "ciou", "{:.3f}"), ("mIoU obj", "miou_object", "{:.3f}"),
            ("mIoU part", "miou_part", "{:.3f}"), ("part->obj IoU", "part_object_iou", "{:.3f}"),
            ("neg FP", "negative_fp", "{:.3f}")],
}
# Your own labelled photos: the same columns as the simulated split, with the part leak.
TABLE_COLUMNS["coco"] = TABLE_COLUMNS["labelme"] = TABLE_COLUMNS["sim"][:5] + [
    ("part leak", "part_leak", "{:.3f}"), ("neg FP", "negative_fp", "{:.3f}")]

TABLE_TITLES: dict[str, str] = {
    "phrasecut": "PhraseCut", "umd": "UMD+GT", "dis5k": "DIS-TE (1-4)", "sim": "Simulated referring test split",
    "coco": "Your labelled photos (COCO)", "labelme": "Your labelled photos (Labelme)",
}


def format_table(dataset: str, metrics: dict[str, Any], model: str = "CLIPU2Net") -> str:
    """A markdown table with the paper's columns for ``dataset`` and one row for ``model``."""
    if dataset not in TABLE_COLUMNS:
        raise ValueError(f"no table layout for {dataset!r}; known: {sorted(TABLE_COLUMNS)}")
    cols = TABLE_COLUMNS[dataset]
    cells = []
    for _, key, fmt in cols:
        v = metrics.get(key)
        cells.append("-" if v is None else fmt.format(v))
    head = "| Model | " + " | ".join(h for h, _, _ in cols) + " |"
    rule = "|---|" + "|".join("---:" for _ in cols) + "|"
    row = f"| {model} | " + " | ".join(cells) + " |"
    return f"**{TABLE_TITLES[dataset]}**\n\n{head}\n{rule}\n{row}\n"
