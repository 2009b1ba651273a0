"""Plots of a servo history (error norm per constraint part, Jacobian condition), as PNG."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from langservo.atomic import replace_into
from langservo.control.types import StepRecord


def _part_name(part: Any, index: int) -> str:
    """Label of a part: a string, or an object with `kind` (e.g. a ConstraintSpec), else its index."""
    if isinstance(part, str):
        return part
    kind = getattr(part, "kind", None)
    return f"{kind} ({getattr(part, 'source', '')})" if kind else f"part {index}"


def plot_history(history: Sequence[StepRecord], path: str | os.PathLike,
                 parts: Sequence[tuple[Any, slice]] | None = None, title: str | None = None) -> Path:
    """Write a PNG with two panels: |e| per constraint part (log) and the Jacobian condition number.

    Args:
        history: the `ServoResult.history` of a run.
        path: output .png; written atomically (temporary file + os.replace).
        parts: optional [(name or ConstraintSpec, slice into the error vector)], e.g. StackedError.parts;
            without it the whole error norm is plotted.
    Lost frames are marked with grey bands.
    """
    if not history:
        raise ValueError("plot_history got an empty history; run the controller first")
    out = Path(path)
    if out.suffix.lower() != ".png":
        raise ValueError(f"plot_history writes PNG; give a path ending in .png, not {out.name!r}")
    steps = np.array([r.iteration for r in history])
    fig = Figure(figsize=(7, 5), dpi=100)
    FigureCanvasAgg(fig)
    ax_e, ax_c = fig.subplots(2, 1, sharex=True)
    chunks = parts if parts else [("|e|", slice(None))]
    for i, (part, sl) in enumerate(chunks):
        norms = np.array([np.linalg.norm(r.error[sl]) if r.error is not None else np.nan for r in history])
        ax_e.semilogy(steps, np.maximum(norms, 1e-6), label=_part_name(part, i))
    for r in history:
        if r.lost:
            for ax in (ax_e, ax_c):
                ax.axvspan(r.iteration - 0.5, r.iteration + 0.5, color="0.85", lw=0)
    ax_e.set_ylabel("error norm (px or sine)")
    ax_e.legend(loc="upper right", fontsize=8)
    ax_e.grid(True, which="both", alpha=0.3)
    cond = np.array([r.jacobian_cond for r in history], dtype=float)
    ax_c.semilogy(steps, np.where(np.isfinite(cond), cond, np.nan), color="tab:red")
    ax_c.set_ylabel("cond(J)")
    ax_c.set_xlabel("iteration")
    ax_c.grid(True, which="both", alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=out.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png")
        replace_into(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out
