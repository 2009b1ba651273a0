"""The README stays short and true: its two first commands, its length, its commands and its links."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from langservo.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(actions[0].choices) if actions else {}


def test_the_first_two_commands_are_make_demo_and_make_test():
    first_block = README.split("```")[1].strip().splitlines()
    assert [line.split()[:2] for line in first_block] == [["make", "demo"], ["make", "test"]]


def test_readme_is_short_and_its_table_rows_are_short():
    lines = README.splitlines()
    assert len(lines) <= 250, f"README.md has {len(lines)} lines; move details to docs/"
    long_rows = [line[:60] for line in lines if line.startswith("|") and len(line) > 300]
    assert not long_rows, f"table rows over 300 characters: {long_rows}"


def test_every_langservo_command_in_the_readme_exists():
    commands = _subcommands(build_parser())
    code = "\n".join(README.split("```")[1::2])
    used = re.findall(r"(?:^|\s{2})langservo ([a-z-]+)(?: ([a-z-]+))?", code, re.M)
    used += re.findall(r"`langservo ([a-z-]+)(?: ([a-z-]+))?", README)
    assert len(used) > 10
    for name, action in used:
        assert name in commands, f"README names `langservo {name}`, which is no command"
        nested = _subcommands(commands[name])
        if nested and action:
            assert action in nested, f"README names `langservo {name} {action}`, which is no command"


def test_every_file_the_readme_links_or_names_exists():
    linked = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README)
    named = re.findall(r"`((?:docs|configs|tests|langservo)/[^`\s]+\.(?:md|py|yaml|png))`", README)
    assert linked and named
    missing = [p for p in linked + named if not (ROOT / p).exists()]
    assert not missing, f"README points to missing files: {missing}"
