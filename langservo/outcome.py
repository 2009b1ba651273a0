"""`PrimitiveOutcome`: what a finishing motion primitive reports, in the simulator and on a real arm.

It lives apart from both so that the simulator's primitives and the task pipeline use one type
without either importing the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class PrimitiveOutcome:
    """Result of one finishing primitive: which one, did it do its motion, and why not."""

    name: str
    ok: bool
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "ok": self.ok, "reason": self.reason}
