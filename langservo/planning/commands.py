"""`langservo plan` and `langservo plan-eval`."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from langservo.planning.evaluation import plan_eval
from langservo.planning.kinds import KindTable
from langservo.planning.llm import LLMError, LLMPlanner
from langservo.planning.rules import RulePlanner

# What a planner raises for a bad instruction or setting: reported as an error, not a traceback.
PLAN_ERRORS = (ValueError, KeyError, FileNotFoundError, LLMError)


def _add_planner_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner", choices=("rules", "llm"), default="rules",
                        help="rule planner (offline, default) or an LLM")
    parser.add_argument("--kinds", metavar="FILE", help="JSON file that extends the object-kind table (rule planner)")
    llm = parser.add_argument_group("LLM planner (OpenAI-compatible chat completions)")
    llm.add_argument("--model", help="model name (env LANGSERVO_LLM_MODEL; default gpt-4o)")
    llm.add_argument("--base-url", help="API base URL, e.g. http://localhost:11434/v1 "
                                        "(env LANGSERVO_LLM_BASE_URL / OPENAI_BASE_URL)")
    llm.add_argument("--api-key", help="API key (env OPENAI_API_KEY); not needed by most local servers")
    llm.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for an answer (default 60)")
    llm.add_argument("--max-retries", type=int, default=2, help="re-asks after an invalid answer (default 2)")
    llm.add_argument("--fallback", choices=("rules",), help="use the rule planner when the LLM fails")
    llm.add_argument("--no-json-mode", action="store_true",
                     help="do not send response_format=json_object (for servers that reject it)")


def planner_from_args(args: argparse.Namespace) -> Any:
    """The planner the options ask for; LLMConfigError / ValueError on bad settings."""
    kinds = KindTable.from_file(args.kinds) if getattr(args, "kinds", None) else KindTable.default()
    rules = RulePlanner(kinds=kinds)
    if args.planner == "rules":
        return rules
    planner = LLMPlanner.from_options(
        fallback=args.fallback, model=args.model, base_url=args.base_url, api_key=args.api_key,
        timeout_s=args.timeout, max_retries=args.max_retries, json_mode=not args.no_json_mode,
    )
    return LLMPlanner(planner.settings, fallback=planner.fallback, rules=rules)


def _cmd_plan(args: argparse.Namespace) -> int:
    try:
        if args.image:
            from langservo.imagefile import open_rgb

            open_rgb(args.image)  # whichever planner: a missing file or a non-image is an error here
        planner = planner_from_args(args)
        plan = planner.plan(args.text, args.image)
    except PLAN_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if plan.origin.startswith("llm (fell back"):
        print(f"warning: {plan.origin}", file=sys.stderr)
    print(plan.to_json())
    return 0


def _cmd_plan_eval(args: argparse.Namespace) -> int:
    try:
        report = plan_eval(planner_from_args(args))
    except PLAN_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(report.to_dict(), indent=2) if args.json else report.to_markdown())
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("plan", help="plan constraints and prompts for a task text (prints JSON)",
                              description="Turn a task text into a plan: context, prompts, constraints.")
    p.add_argument("text", help='the instruction, e.g. "put the lemon in the bowl"')
    p.add_argument("--image", metavar="FILE", help="first camera image (sent to the LLM planner)")
    _add_planner_options(p)
    p.set_defaults(func=_cmd_plan)

    e = subparsers.add_parser("plan-eval", help="score a planner against the task table",
                              description="Constraint accuracy per row of the paper's table, beside GPT-4o's.")
    _add_planner_options(e)
    e.add_argument("--json", action="store_true", help="print one JSON object instead of a markdown table")
    e.set_defaults(func=_cmd_plan_eval)
