"""Command-line plumbing shared by every `mjx-peg` subcommand: bad input is one line, exit 2.

A subcommand raises `UsageError` (or ValueError) for bad input from the command line or a
file it names; `mjx_peg.cli.main` prints it as `mjx-peg NAME: message` and exits with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import io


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

    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(cls, args=argv, prog=prog, description=description, default=default)
    except SystemExit as exit_:
        if not exit_.code:
            return None
        raise UsageError(f"{_boxed_message(captured.getvalue())} (see {prog} --help)") from None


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
