"""`python3 -m train.ablation`: training runs of a preset's variants and seeds, side by side.

Each variant is a name and `mjx-peg train` overrides (`--config.FIELD VALUE ...`); each
(variant, seed) is a full `mjx-peg train` run in its own process and run folder, up to
`--parallel` at once. The table reads every run's `eval.jsonl`: greedy success at each
evaluation, the env steps and wall-clock seconds of the first evaluation at or above each
target, and the final evaluation. Nothing is inferred: a run that never reaches a target
shows "-".

    python3 -m train.ablation --preset cpu --seeds 0 1 --parallel 4 --out runs/ablation \\
        --variant preset= --variant shift2="--config.augment-pad 2"
"""

from __future__ import annotations

import bisect
import csv
import dataclasses
import json
import os
import pathlib
import shlex
import statistics
import subprocess
import sys
import time

from mjx_peg.usage import ArgumentParser, UsageError

TARGETS = (0.8, 0.9, 0.95)
SUMMARY_FILE = "summary.json"


@dataclasses.dataclass(frozen=True)
class Variant:
    """A named set of `mjx-peg train` overrides."""

    name: str
    overrides: tuple[str, ...]


def parse_variant(text: str) -> Variant:
    """`NAME=ARGS` (ARGS split as a shell would) into a Variant; `NAME=` is the preset as it is."""
    name, sep, args = text.partition("=")
    if not sep or not name or not name.replace("-", "").replace("_", "").isalnum():
        raise UsageError(f"--variant {text!r}: expected NAME=ARGS with a name of letters, digits, - and _")
    try:
        return Variant(name, tuple(shlex.split(args)))
    except ValueError as error:
        raise UsageError(f"--variant {text!r}: {error}") from None


def run_command(preset: str, variant: Variant, seed: int, run_dir: pathlib.Path) -> list[str]:
    """The `mjx-peg train` command line of one run."""
    return [
        sys.executable,
        "-m",
        "mjx_peg.cli",
        "train",
        "--preset",
        preset,
        "--run-dir",
        str(run_dir),
        "--config.seed",
        str(seed),
        *variant.overrides,
    ]


def read_evaluations(run_dir: pathlib.Path) -> list[dict]:
    """The run's evaluation records (`eval.jsonl`), in order; [] if it wrote none."""
    path = run_dir / "eval.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def read_episode_steps(run_dir: pathlib.Path) -> list[int]:
    """The env step at which each finished training episode ended (`episodes.csv`), in order;
    [] if the run wrote none."""
    path = run_dir / "episodes.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [int(row["env_step"]) for row in csv.DictReader(f)]


def summarize_run(evaluations: list[dict], targets=TARGETS, episode_steps: list[int] | None = None) -> dict:
    """Success curve, first evaluation at or above each target, best and final of one run. With
    `episode_steps` (`read_episode_steps`), each target also counts the training episodes that
    had ended by then (all envs together: the paper's "episodes to convergence")."""
    curve = [(e["env_steps"], e["success_rate"], e["wall_seconds"]) for e in evaluations]
    ended = sorted(episode_steps or [])
    first = {}
    for target in targets:
        hit = next(((steps, wall) for steps, success, wall in curve if success >= target), None)
        first[f"{target:g}"] = None if hit is None else {"env_steps": hit[0], "wall_seconds": hit[1]}
        if hit is not None and episode_steps is not None:
            first[f"{target:g}"]["episodes"] = bisect.bisect_right(ended, hit[0])
    return {
        "curve": curve,
        "first_at": first,
        "best": max((success for _, success, _ in curve), default=None),
        "final": curve[-1][1] if curve else None,
        "final_env_steps": curve[-1][0] if curve else None,
        "looping": evaluations[-1].get("failures_looping") if evaluations else None,
    }


def _mean(values):
    values = [v for v in values if v is not None]
    return statistics.fmean(values) if values else None


def format_table(summary: dict, targets=TARGETS) -> str:
    """One row per variant: seeds, mean final and best success, env steps to each target (per seed)."""
    header = ["variant", "seeds", "final", "best"] + [f"steps to {t:.0%}" for t in targets]
    header += [f"episodes to {targets[-1]:.0%}", "wall s"]
    rows = [header]
    for name, runs in summary["variants"].items():
        finals = [r["final"] for r in runs.values()]
        bests = [r["best"] for r in runs.values()]
        walls = [r["wall_seconds"] for r in runs.values()]
        cells = [name, str(len(runs)), _pct(_mean(finals)), _pct(_mean(bests))]
        for target in targets:
            hits = [r["first_at"][f"{target:g}"] for r in runs.values()]
            cells.append(" ".join("-" if h is None else f"{h['env_steps'] / 1000:.0f}k" for h in hits))
        cells.append(" ".join("-" if h is None else str(h.get("episodes", "?")) for h in hits))
        cells.append(f"{_mean(walls):.0f}")
        rows.append(cells)
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)) for row in rows)


def _pct(value) -> str:
    return "-" if value is None else f"{value:.1%}"


def run_ablation(preset, variants, seeds, out: pathlib.Path, parallel: int, report=print) -> dict:
    """Runs every (variant, seed), `parallel` at once; writes and returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(v, s) for v in variants for s in seeds]
    pending, running, results = list(jobs), {}, {}

    def summary() -> dict:
        return {
            "preset": preset,
            "seeds": list(seeds),
            "overrides": {v.name: list(v.overrides) for v in variants},
            "variants": {v.name: results[v.name] for v in variants if v.name in results},
        }

    while pending or running:
        while pending and len(running) < parallel:
            variant, seed = pending.pop(0)
            run_dir = out / f"{variant.name}-seed{seed}"
            log = open(out / f"{variant.name}-seed{seed}.log", "w")  # noqa: SIM115 (closed when it ends)
            command = run_command(preset, variant, seed, run_dir)
            process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())
            running[process] = (variant, seed, run_dir, log, time.perf_counter())
        time.sleep(0.5)
        for process in [p for p in running if p.poll() is not None]:
            variant, seed, run_dir, log, started = running.pop(process)
            log.close()
            run = summarize_run(read_evaluations(run_dir), episode_steps=read_episode_steps(run_dir))
            run.update(exit_status=process.returncode, wall_seconds=time.perf_counter() - started)
            results.setdefault(variant.name, {})[str(seed)] = run
            report(
                f"{variant.name} seed {seed}: exit {process.returncode}, final {_pct(run['final'])}, "
                f"best {_pct(run['best'])}, {run['wall_seconds']:.0f} s"
            )
            (out / SUMMARY_FILE).write_text(json.dumps(summary(), indent=1))  # what is done so far
    return summary()


def main(argv: list[str] | None = None) -> int:
    """The command line; exit status 2 for bad arguments."""
    parser = ArgumentParser(prog="python3 -m train.ablation", description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="cpu", help="training preset every variant starts from")
    parser.add_argument("--variant", action="append", required=True, help="NAME=ARGS: mjx-peg train overrides")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of each variant")
    parser.add_argument("--parallel", type=int, default=1, help="runs at once")
    parser.add_argument("--out", type=pathlib.Path, required=True, help="folder of the runs and summary.json")
    try:
        args = parser.parse_args(argv)
        variants = [parse_variant(text) for text in args.variant]
        if len({v.name for v in variants}) != len(variants):
            raise UsageError("--variant: two variants share a name")
        if args.parallel < 1:
            raise UsageError("--parallel: must be at least 1")
    except UsageError as error:
        print(f"train.ablation: {error}", file=sys.stderr)
        return 2
    result = run_ablation(args.preset, variants, args.seeds, args.out, args.parallel)
    print(format_table(result))
    return 0 if all(r["exit_status"] == 0 for runs in result["variants"].values() for r in runs.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
