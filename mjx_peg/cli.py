"""The `mjx-peg` command: one entry point, a subcommand per job.

    mjx-peg train [OPTIONS]          train a policy (see `mjx-peg train --help`)
    mjx-peg eval CHECKPOINT          evaluate a checkpoint's greedy policy
    mjx-peg bench env|train|memory|gym|learner  benchmarks
    mjx-peg scene --write | --check  regenerate or check the shipped scene files
    mjx-peg teleop [OPTIONS]         interactive semi-autonomous session (see `mjx-peg teleop --help`)
    mjx-peg study run|simulate|report  the user study

Every subcommand exits with status 2 and a one-line message on bad input. Compiled programs
are cached on disk (`mjx_peg.compile_cache`; `MJX_PEG_COMPILE_CACHE=off` turns it off).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import os
import sys

# Subcommand -> "module:function"; each function takes the remaining argv and returns an
# exit status. Modules are imported on demand so `mjx-peg --help` stays fast.
SUBCOMMANDS = {
    "train": ("train.cli:train_main", "train a Double DQN policy on batched MJX envs"),
    "eval": ("train.cli:eval_main", "evaluate a checkpoint's greedy policy"),
    "bench": ("mjx_peg.bench:main", "benchmarks: `bench env|train|memory|gym|learner`"),
    "scene": ("mjx_peg.cli:scene_main", "regenerate or check the shipped MJCF scene files"),
    "teleop": ("teleop.cli:main", "interactive semi-autonomous session (policy + handheld controller)"),
    "study": ("teleop.study.cli:main", "the user study: `study run`, `study simulate`, `study report`"),
}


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
    """The message inside tyro's error box (its title row, then the message; drawn in Unicode
    or ASCII, depending on the stream)."""
    rows = [line.strip().strip("│|╭╮╰╯+").strip("─- ") for line in text.splitlines()]
    rows = [row for row in rows if row and not row.startswith(("For full helptext", "mjx-peg ", "python3 -m "))]
    if len(rows) < 2:
        return text.strip() or "bad arguments"
    message = rows[1]  # rows[0] is the box's title
    if message.endswith(":") and len(rows) > 2:  # "Missing from ...:" then what is missing
        message = f"{message} {rows[2]}"
    return message


def scene_main(argv: list[str]) -> int:
    """`mjx-peg scene --write | --check`."""
    from mjx_peg import scene
    from mjx_peg.dimensions import scene_dimensions

    parser = ArgumentParser(prog="mjx-peg scene", description="Regenerate or check the shipped MJCF scene files.")
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--write", action="store_true", help="write mjx_peg/assets/*.xml from the dimensions")
    action.add_argument("--check", action="store_true", help="exit 2 if a shipped scene file is stale")
    args = parser.parse_args(argv)
    if args.write:
        for path in scene.write_assets():
            print(f"wrote {path}")
        return 0
    if args.check:
        stale = [
            str(scene.asset_path(layout))
            for layout in ("paper", "fls")
            if scene.asset_path(layout).read_text() != scene.build_scene_xml(scene_dimensions(layout))
        ]
        if stale:
            raise UsageError(f"stale scene file(s), run `mjx-peg scene --write`: {', '.join(stale)}")
        print("scene files are current")
    return 0


def _usage() -> str:
    lines = ["usage: mjx-peg SUBCOMMAND [ARGS]", "", "subcommands:"]
    lines += [f"  {name:<8} {help_}" for name, (_, help_) in SUBCOMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Runs a subcommand; returns its exit status (2 for bad input)."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"mjx-peg: unknown subcommand {name!r}\n{_usage()}", file=sys.stderr)
        return 2
    module_name, function_name = SUBCOMMANDS[name][0].split(":")
    function = getattr(importlib.import_module(module_name), function_name)
    try:
        if name != "scene":
            from mjx_peg.compile_cache import enable_from_environment

            enable_from_environment(default_on=name != "bench")
        return int(function(rest) or 0)
    except (UsageError, ValueError) as error:
        print(f"mjx-peg {name}: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # a path that is missing or cannot be created, read or written
        print(f"mjx-peg {name}: {_os_error_line(error)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `mjx-peg ... | head`: the reader left
        sys.stderr = open(os.devnull, "w")  # noqa: SIM115 (Python's exit flush would complain again)
        return 141
    except KeyboardInterrupt as interrupt:  # Ctrl+C: one line (training saved a checkpoint first)
        print(f"mjx-peg {name}: {interrupt or 'interrupted'}", file=sys.stderr)
        return 130


def _os_error_line(error: OSError) -> str:
    """An OSError as one line naming the path: "cannot write runs/x: Permission denied"."""
    if error.filename is None:
        return str(error)
    target = f"{error.filename} -> {error.filename2}" if error.filename2 else str(error.filename)
    return f"{target}: {error.strerror or error}"


if __name__ == "__main__":
    # Run as `python -m mjx_peg.cli`, this file is `__main__`, and its UsageError is not the one
    # the subcommands import from `mjx_peg.cli`: dispatch through the imported module.
    from mjx_peg import cli as _cli

    sys.exit(_cli.main())
