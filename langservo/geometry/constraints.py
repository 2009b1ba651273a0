"""The paper's four base geometric constraints and the stacked task error.

Paper, eq. (visual_tasks):

    e_pp  = f2 - f1                     (2 values, px)
    e_pl  = f1 . f34                    (1 value, px)
    e_ll  = f1 . f34 (+) f2 . f34       (2 values stacked here, px; summed form optional)
    e_par = f12 x f34                   (1 value: sine of the angle between the lines)

Lines are normalised (a^2 + b^2 = 1), so point-line products are signed distances in pixels.
Each constraint is a function (`p2p`, `p2l`, `l2l`, `par`) and a small object (`PointToPoint`, ...)
with a name and an error dimension that reads the features its `ConstraintSpec` binds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from langservo.geometry.features import SaliencyFeatures
from langservo.geometry.homogeneous import homogeneous, normalize_line
from langservo.geometry.spec import ConstraintSpec

# ---------------------------------------------------------------- functions of points and lines


def p2p(f1: np.ndarray, f2: np.ndarray) -> np.ndarray:
    """Point-to-point error f2 - f1 in px, shape (2,): (du, dv) from f1 to f2."""
    return homogeneous(f2)[:2] - homogeneous(f1)[:2]


def p2l(f1: np.ndarray, f34: np.ndarray) -> np.ndarray:
    """Point-to-line error f1 . f34: signed distance of f1 from the line in px, shape (1,)."""
    return np.array([homogeneous(f1) @ normalize_line(f34)])


def l2l(f1: np.ndarray, f2: np.ndarray, f34: np.ndarray, summed: bool = False) -> np.ndarray:
    """Line-to-line error: distances of the two points f1, f2 (on line f12) from line f34, px.

    Default (stacked): shape (2,) = (f1 . f34, f2 . f34), zero exactly when both points lie on
    f34, i.e. the lines coincide. The paper's summed scalar f1 . f34 + f2 . f34 (shape (1,),
    ``summed=True``) equals twice the distance of the midpoint of f1 f2, so it is also zero when
    f12 merely crosses f34 at its midpoint at any angle: the rotational misalignment is invisible
    to the controller. Stacking keeps both distances, which is why it is the default.
    """
    line = normalize_line(f34)
    d = np.array([homogeneous(f1) @ line, homogeneous(f2) @ line])
    return np.array([d.sum()]) if summed else d


def par(f12: np.ndarray, f34: np.ndarray) -> np.ndarray:
    """Parallel-line error: signed sine of the angle from line f12 to line f34, shape (1,).

    The paper's f12 x f34 has, for normalised lines, the sine a1 b2 - a2 b1 as its parallelism
    part; its sign flips when either line is given the opposite direction (a, b, c) -> -(a, b, c),
    and PCA cannot tell a line's direction. So the result is multiplied by the sign of the
    cosine a1 a2 + b1 b2: it then depends only on the undirected lines, equals sin(phi) for the
    acute angle phi in (-90, 90] deg from f12 to f34 (positive = clockwise on screen, v down),
    and is zero exactly when the lines are parallel. The price is a jump from +1 to -1 at 90 deg,
    which is unavoidable for undirected lines.
    """
    l1 = normalize_line(f12)
    l2 = normalize_line(f34)
    sine = l1[0] * l2[1] - l2[0] * l1[1]
    cosine = l1[0] * l2[0] + l1[1] * l2[1]
    return np.array([-sine if cosine < 0 else sine])


# ---------------------------------------------------------------- constraint objects


class Constraint(Protocol):
    """A base constraint: a name, an error dimension, and its error from two feature sets."""

    name: str
    dim: int
    units: tuple[str, ...]  # per component: "px" or "sine"
    labels: tuple[str, ...]  # per component, e.g. ("du", "dv")

    def error(self, source: SaliencyFeatures, target: SaliencyFeatures) -> np.ndarray:
        """Error of `source` features against `target` features, shape (dim,)."""
        ...


@dataclass(frozen=True)
class PointToPoint:
    """p2p: point(source) -> point(target), e = f_target - f_source, (du, dv) px."""

    name: str = "p2p"
    dim: int = 2
    units: tuple[str, ...] = ("px", "px")
    labels: tuple[str, ...] = ("du", "dv")

    def error(self, source: SaliencyFeatures, target: SaliencyFeatures) -> np.ndarray:
        return p2p(source.point, target.point)


@dataclass(frozen=True)
class PointToLine:
    """p2l: point(source) on line(target), e = f_source . l_target, px."""

    name: str = "p2l"
    dim: int = 1
    units: tuple[str, ...] = ("px",)
    labels: tuple[str, ...] = ("d",)

    def error(self, source: SaliencyFeatures, target: SaliencyFeatures) -> np.ndarray:
        return p2l(source.point, target.line)


@dataclass(frozen=True)
class LineToLine:
    """l2l: both endpoints of line(source) on line(target); stacked (2 px) or summed (1 px), see `l2l`."""

    summed: bool = False
    name: str = "l2l"

    @property
    def dim(self) -> int:
        return 1 if self.summed else 2

    @property
    def units(self) -> tuple[str, ...]:
        return ("px",) * self.dim

    @property
    def labels(self) -> tuple[str, ...]:
        return ("d1+d2",) if self.summed else ("d1", "d2")

    def error(self, source: SaliencyFeatures, target: SaliencyFeatures) -> np.ndarray:
        return l2l(source.endpoints[0], source.endpoints[1], target.line, summed=self.summed)


@dataclass(frozen=True)
class Parallel:
    """par: line(source) parallel to line(target), e = signed sine of the angle (unitless)."""

    name: str = "par"
    dim: int = 1
    units: tuple[str, ...] = ("sine",)
    labels: tuple[str, ...] = ("sin",)

    def error(self, source: SaliencyFeatures, target: SaliencyFeatures) -> np.ndarray:
        return par(source.line, target.line)


def constraint_for(kind: str, l2l_summed: bool = False) -> PointToPoint | PointToLine | LineToLine | Parallel:
    """The constraint object for a kind name ("p2p", "p2l", "l2l", "par")."""
    if kind == "p2p":
        return PointToPoint()
    if kind == "p2l":
        return PointToLine()
    if kind == "l2l":
        return LineToLine(summed=l2l_summed)
    if kind == "par":
        return Parallel()
    raise ValueError(f"unknown constraint kind {kind!r}; expected one of p2p, p2l, l2l, par")


# ---------------------------------------------------------------- stacking


class TargetLostError(RuntimeError):
    """A feature a constraint needs is lost (or missing) in this frame."""


@dataclass(frozen=True)
class StackedError:
    """The task error: all constraint errors in spec order, concatenated.

    Attributes:
        vector: (M,) float64; px for p2p/p2l/l2l components, sine for par.
        parts: (spec, slice) per constraint, in the order of the specs given; ``vector[slice]``
            is that constraint's error.
        units: (M,) "px" or "sine" per component.
        labels: (M,) component names such as "p2p.du", "l2l.d2", "par.sin".
    """

    vector: np.ndarray
    parts: list[tuple[ConstraintSpec, slice]]
    units: tuple[str, ...]
    labels: tuple[str, ...]

    def tolerances(self, px: float = 1.0, sine: float = 0.01) -> np.ndarray:
        """Per-component convergence thresholds, (M,): `px` for pixel errors, `sine` for par."""
        return tolerances_for_units(self.units, px=px, sine=sine)

    def part(self, spec: ConstraintSpec) -> np.ndarray:
        """The error of one constraint (the first with this spec)."""
        for s, sl in self.parts:
            if s == spec:
                return self.vector[sl]
        raise KeyError(f"{spec} is not part of this error; parts are {[s for s, _ in self.parts]}")

    def converged(self, px: float = 1.0, sine: float = 0.01) -> bool:
        """Whether every component is within its tolerance."""
        return bool(np.all(np.abs(self.vector) <= self.tolerances(px=px, sine=sine)))


def tolerances_for_units(units: Sequence[str], px: float = 1.0, sine: float = 0.01) -> np.ndarray:
    """(M,) thresholds from per-component units ("px" or "sine")."""
    if px <= 0 or sine <= 0:
        raise ValueError(f"tolerances must be positive, got px={px}, sine={sine}")
    return np.array([px if u == "px" else sine for u in units], dtype=np.float64)


def error_layout(
    specs: Sequence[ConstraintSpec], l2l_summed: bool = False
) -> tuple[list[tuple[ConstraintSpec, slice]], tuple[str, ...], tuple[str, ...]]:
    """Parts, units and labels of the stacked error of `specs`, known before any frame is seen."""
    if len(specs) == 0:
        raise ValueError("no constraints given; a task needs at least one of p2p, p2l, l2l, par")
    parts: list[tuple[ConstraintSpec, slice]] = []
    units: list[str] = []
    labels: list[str] = []
    start = 0
    for spec in specs:
        if not isinstance(spec, ConstraintSpec):
            raise TypeError(f"expected ConstraintSpec, got {type(spec).__name__}: {spec!r}")
        c = constraint_for(spec.kind, l2l_summed)
        parts.append((spec, slice(start, start + c.dim)))
        units.extend(c.units)
        labels.extend(f"{c.name}.{lab}" for lab in c.labels)
        start += c.dim
    return parts, tuple(units), tuple(labels)


def tolerances_for(
    specs: Sequence[ConstraintSpec], px: float = 1.0, sine: float = 0.01, l2l_summed: bool = False
) -> np.ndarray:
    """(M,) thresholds for the stacked error of `specs` (for the controller, before the first frame)."""
    _, units, _ = error_layout(specs, l2l_summed)
    return tolerances_for_units(units, px=px, sine=sine)


def _lost_sources(specs: Sequence[ConstraintSpec], features: Mapping[str, SaliencyFeatures]) -> list[str]:
    used = {name for spec in specs for name in (spec.source, spec.target)}
    return sorted(name for name in used if name not in features or features[name].lost)


def stack_errors(
    specs: Sequence[ConstraintSpec], features: Mapping[str, SaliencyFeatures], l2l_summed: bool = False
) -> StackedError:
    """Stack the errors of `specs` from named features ("gripper", "carried", "target").

    Raises `TargetLostError` when a bound feature is missing or lost; see `constraint_errors` for
    the variant that returns None instead.
    """
    parts, units, labels = error_layout(specs, l2l_summed)
    lost = _lost_sources(specs, features)
    if lost:
        reasons = [f"{n}: {features[n].reason if n in features else 'not given'}" for n in lost]
        raise TargetLostError("features lost: " + "; ".join(reasons))
    vector = np.empty(len(units), dtype=np.float64)
    for spec, sl in parts:
        c = constraint_for(spec.kind, l2l_summed)
        vector[sl] = c.error(features[spec.source], features[spec.target])
    return StackedError(vector=vector, parts=parts, units=units, labels=labels)


def constraint_errors(
    specs: Sequence[ConstraintSpec], features: Mapping[str, SaliencyFeatures], l2l_summed: bool = False
) -> StackedError | None:
    """`stack_errors`, or None when any feature the specs use is lost (the controller's "target lost")."""
    error_layout(specs, l2l_summed)  # refuse bad specs loudly, lost or not
    if _lost_sources(specs, features):
        return None
    return stack_errors(specs, features, l2l_summed)
