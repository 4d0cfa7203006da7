"""Command-line plumbing shared by every `mjx-peg` subcommand: bad input is one line, exit 2.

A subcommand raises `UsageError` (or ValueError) for bad input from the command line or a
file it names; `mjx_peg.cli.main` prints it as `mjx-peg NAME: message` and exits with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import io
import re


class UsageError(Exception):
    """Bad input from the command line or a file it names: exit status 2."""


class ArgumentParser(argparse.ArgumentParser):
    """An argparse parser whose errors are a UsageError (one line, exit 2), not usage text."""

    def error(self, message: str):
        raise UsageError(f"{message} (see {self.prog} --help)")


def parse_dataclass_args(cls, argv: list[str], *, prog: str, description: str | None = None, default=None):
    """`tyro.cli` for a subcommand: `--help` prints the help and returns None; bad arguments
    raise a UsageError of one line (tyro's message without its box)."""
    import tyro

    _dedent_docstrings_before_joining_their_lines()
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(cls, args=argv, prog=prog, description=description, default=default)
    except SystemExit as exit_:
        if not exit_.code:
            return None
        raise UsageError(f"{_boxed_message(captured.getvalue())} (see {prog} --help)") from None


def _dedent_docstrings_before_joining_their_lines() -> None:
    """tyro (1.0) joins the lines of a field's docstring into one paragraph only where a line
    starts with a letter, and it looks before it dedents: every indented second line of a
    multi-line docstring kept its break, and `--help` showed the source's wrapping inside its
    own ("(default: a new" on one row, "runs/<preset>-..." on the next). Here a helptext is
    dedented first, then its lines are joined, except at blank lines (paragraphs) and before
    list items ("- ", "* "). tyro offers no hook for this: a tyro without the function keeps
    its own joining."""
    import tyro

    strings = getattr(tyro, "_strings", None)
    join = getattr(strings, "remove_single_line_breaks", None)
    if join is None or getattr(join, "dedents_first", False):
        return

    def join_wrapped_lines(helptext: str) -> str:
        paragraphs = []
        for paragraph in re.split(r"\n\s*\n", inspect.cleandoc(helptext)):
            lines = [line.strip() for line in paragraph.splitlines()] or [""]
            text = lines[0]
            for line in lines[1:]:  # a list item starts a row of its own
                text += ("\n" if line.startswith(("- ", "* ")) else " ") + line
            paragraphs.append(text)
        return "\n\n".join(paragraphs)

    join_wrapped_lines.dedents_first = True
    strings.remove_single_line_breaks = join_wrapped_lines


def _boxed_message(text: str) -> str:
    """The message inside tyro's error box (its title row, then the message, wrapped over as
    many rows as it needs, up to the box's rule; drawn in Unicode or ASCII, depending on the
    stream)."""
    rows = [line.strip().strip("│|╭╮╰╯+").strip() for line in text.splitlines()]
    has_text = [bool(row.strip("─- ")) for row in rows]
    if sum(has_text) < 2:
        return text.strip() or "bad arguments"
    title = has_text.index(True)  # the box's top edge carries its title
    message = []
    for row, text_row in zip(rows[title + 1 :], has_text[title + 1 :], strict=True):
        if message and not text_row:  # the rule under the message
            break
        if text_row and row.startswith(("For full helptext", "mjx-peg ", "python3 -m ")):
            break
        if text_row:
            message.append(row)
    return " ".join(message) or text.strip()


def os_error_line(error: OSError) -> str:
    """An OSError as one line naming the path: "cannot write runs/x: Permission denied"."""
    if error.filename is None:
        return str(error)
    target = f"{error.filename} -> {error.filename2}" if error.filename2 else str(error.filename)
    return f"{target}: {error.strerror or error}"
