"""MkDocs hook: the command-line page shows each command's ``--help`` as argparse prints it, so the
page cannot drift from the program. A line ``<!-- help: COMMAND -->`` becomes that help text."""

from __future__ import annotations

import os
import re

MARKER = re.compile(r"^<!-- help: (?P<command>[a-z]*) -->$", re.MULTILINE)


def _help_text(command: str) -> str:
    from mdann.cli import build_parser

    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal's width; the page should not depend on it
    parser = build_parser()
    if command:
        parser = next(action for action in parser._subparsers._group_actions if action.choices).choices[command]
    return parser.format_help()


def on_page_markdown(markdown: str, page, config, files) -> str:
    return MARKER.sub(lambda match: f"```text\n{_help_text(match['command']).rstrip()}\n```", markdown)
