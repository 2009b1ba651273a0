"""Constraint planning: which constraints a task needs and which prompts give their features.

    from langservo.planning import Plan, Prompts, RulePlanner, LLMPlanner, plan_eval
    plan = RulePlanner().plan("put the lemon in the bowl")        # offline, the default
    plan = LLMPlanner.from_options(model="gpt-4o").plan(text, image)  # the paper's GPT-4o baseline
    report = plan_eval(RulePlanner())                              # accuracy against the task table

The names load on first access (see `langservo.lazy`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "PlanEvalReport": "evaluation", "PlanScore": "evaluation", "RowScore": "evaluation",
    "load_reworded": "evaluation", "plan_eval": "evaluation", "plan_matches": "evaluation",
    "make_planner": "factory",
    "DEFAULT_KINDS": "kinds", "KindTable": "kinds", "ObjectKind": "kinds", "UnknownObjectError": "kinds",
    "LLMAnswerError": "llm", "LLMConfigError": "llm", "LLMError": "llm", "LLMPlanner": "llm",
    "LLMRequestError": "llm", "LLMSettings": "llm",
    "CONTEXT_PRIMITIVES": "plan", "PRIMITIVES": "plan", "Plan": "plan", "PlanValidationError": "plan",
    "Prompts": "plan",
    "InstructionError": "rules", "ParsedInstruction": "rules", "RulePlanner": "rules",
    "parse_instruction": "rules",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from .evaluation import PlanEvalReport, PlanScore, RowScore, load_reworded, plan_eval, plan_matches
    from .factory import make_planner
    from .kinds import DEFAULT_KINDS, KindTable, ObjectKind, UnknownObjectError
    from .llm import LLMAnswerError, LLMConfigError, LLMError, LLMPlanner, LLMRequestError, LLMSettings
    from .plan import CONTEXT_PRIMITIVES, PRIMITIVES, Plan, PlanValidationError, Prompts
    from .rules import InstructionError, ParsedInstruction, RulePlanner, parse_instruction

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
