"""MkDocs hook: the command-line reference, generated from the `snake` parser at build time.

docs/cli.md holds the line ``<!-- cli-reference -->``; this hook replaces it with one section per command, built
from ``snake_mj.cli.main.build_parser()`` (the parser `snake` itself runs), so the page can never disagree with the
command. ``python docs/hooks/cli_reference.py`` prints the generated Markdown.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

MARKER = "<!-- cli-reference -->"
ROOT = Path(__file__).resolve().parents[2]


def _cell(text: str) -> str:
    """Text safe inside a Markdown table cell."""
    return " ".join(str(text).split()).replace("|", "\\|").replace("<", "&lt;").replace(">", "&gt;")


def _help(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """The action's help with %(default)s and friends expanded, as `--help` prints it."""
    if not action.help:
        return ""
    return parser._get_formatter()._expand_help(action)


def _default(action: argparse.Action) -> str:
    if action.required:
        return "required"
    if action.default in (None, argparse.SUPPRESS) or isinstance(action, (argparse._StoreTrueAction,
                                                                           argparse._HelpAction)):
        return ""
    return f"`{action.default}`"


def _option(action: argparse.Action) -> str:
    names = ", ".join(f"`{s}`" for s in action.option_strings) or f"`{action.dest}`"
    if action.nargs != 0:
        if action.choices:
            names += " {" + ", ".join(map(str, action.choices)) + "}"
        elif action.option_strings:
            names += f" {_cell(action.metavar or action.dest.upper())}"
    return names


def command_section(name: str, parser: argparse.ArgumentParser, summary: str) -> list[str]:
    """One command: what it does, its usage line and a table of its options per argument group."""
    lines = [f"### `snake {name}`", "", _cell(summary) + ".", ""]
    if parser.description and parser.description.strip() != summary.strip():
        lines += [" ".join(parser.description.split()), ""]
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps the usage to the terminal's width: the page's is fixed
    try:
        usage = parser.format_usage().strip().removeprefix("usage: ")
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old
    lines += ["```text", usage, "```", ""]
    for group in parser._action_groups:
        actions = [a for a in group._group_actions
                   if a.help is not argparse.SUPPRESS and not isinstance(a, argparse._HelpAction)]
        if not actions:
            continue
        title = {"positional arguments": "Arguments", "optional arguments": "Options",
                 "options": "Options"}.get(group.title or "", group.title or "Options")
        lines += [f"**{_cell(title)}**", "", "| option | default | meaning |", "|---|---|---|"]
        lines += [f"| {_option(a)} | {_default(a)} | {_cell(_help(parser, a))} |" for a in actions]
        lines.append("")
    return lines


def cli_reference() -> str:
    """The whole reference as Markdown: the commands' list, then one section per command."""
    sys.path.insert(0, str(ROOT))
    from snake_mj.cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    summaries = {c.dest: c.help or "" for c in sub._choices_actions}
    lines = ["| command | what it does |", "|---|---|"]
    lines += [f"| [`snake {n}`](#snake-{n}) | {_cell(summaries.get(n, ''))} |" for n in sub.choices]
    lines.append("")
    for name, p in sub.choices.items():
        lines += command_section(name, p, summaries.get(name, ""))
    return "\n".join(lines)


def on_page_markdown(markdown: str, page, **kwargs) -> str:  # noqa: ARG001 (the MkDocs hook's signature)
    if MARKER in markdown:
        return markdown.replace(MARKER, cli_reference())
    return markdown


if __name__ == "__main__":
    print(cli_reference())
