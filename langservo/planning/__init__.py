"""Constraint planning: which constraints a task needs and which prompts give their features.

    from langservo.planning import Plan, Prompts, RulePlanner, LLMPlanner, plan_eval
    plan = RulePlanner().plan("put the lemon in the bowl")        # offline, the default
    plan = LLMPlanner.from_options(model="gpt-4o").plan(text, image)  # the paper's GPT-4o baseline
    report = plan_eval(RulePlanner())                              # accuracy against the task table
"""

from langservo.planning.evaluation import PlanEvalReport, PlanScore, RowScore, load_reworded, plan_eval, plan_matches
from langservo.planning.kinds import DEFAULT_KINDS, KindTable, ObjectKind, UnknownObjectError
from langservo.planning.llm import (
    LLMAnswerError,
    LLMConfigError,
    LLMError,
    LLMPlanner,
    LLMRequestError,
    LLMSettings,
)
from langservo.planning.plan import CONTEXT_PRIMITIVES, PRIMITIVES, Plan, PlanValidationError, Prompts
from langservo.planning.rules import InstructionError, ParsedInstruction, RulePlanner, parse_instruction

__all__ = [
    "CONTEXT_PRIMITIVES", "DEFAULT_KINDS", "PRIMITIVES",
    "InstructionError", "KindTable", "LLMAnswerError", "LLMConfigError", "LLMError", "LLMPlanner",
    "LLMRequestError", "LLMSettings", "ObjectKind", "ParsedInstruction", "Plan", "PlanEvalReport",
    "PlanScore", "PlanValidationError", "Prompts", "RowScore", "RulePlanner", "UnknownObjectError",
    "load_reworded", "make_planner", "parse_instruction", "plan_eval", "plan_matches",
]


def make_planner(name: str = "rules", **options):  # noqa: ANN001, ANN201 - thin convenience
    """"rules" -> RulePlanner(); "llm" -> LLMPlanner.from_options(**options) (fallback=, model=, ...)."""
    if name == "rules":
        return RulePlanner(**options)
    if name == "llm":
        return LLMPlanner.from_options(**options)
    raise ValueError(f"unknown planner {name!r}; expected 'rules' or 'llm'")
