"""A planner by name, as the CLI and the ROS node choose one."""

from __future__ import annotations

from langservo.planning.llm import LLMPlanner
from langservo.planning.rules import RulePlanner


def make_planner(name: str = "rules", **options):  # noqa: ANN001, ANN201 - thin convenience
    """"rules" -> RulePlanner(); "llm" -> LLMPlanner.from_options(**options) (fallback=, model=, ...)."""
    if name == "rules":
        return RulePlanner(**options)
    if name == "llm":
        return LLMPlanner.from_options(**options)
    raise ValueError(f"unknown planner {name!r}; expected 'rules' or 'llm'")
