"""The `langservo` command.

Each subsystem registers its own subcommands from a module that exposes
``register(subparsers) -> None``; this file only assembles them, so that adding a command never
touches another subsystem's code.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Sequence

# Modules that add subcommands, in help order.
COMMAND_MODULES: tuple[str, ...] = (
    "langservo.pipeline.commands",      # servo, demo, suite
    "langservo.segmentation.commands",  # segment, model-info
    "langservo.planning.commands",      # plan, plan-eval
    "langservo.data.commands",          # datagen
    "langservo.training.commands",      # train
    "langservo.evaluation.commands",    # eval
    "langservo.weights.commands",       # weights list/fetch/convert
    "langservo.app.commands",           # app (web page; needs the [app] extra)
    "langservo.ros.commands",           # ros node, ros sim
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="langservo",
        description="Robot manipulation from words: CLIPU2Net segmentation, geometric constraints, UIBVS.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        # A subsystem that is not part of this install yet simply adds no commands.
        if importlib.util.find_spec(name) is None:
            continue
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
