"""`mjx-peg bench BENCHMARK ...`: dispatches to a benchmark of this package."""

from __future__ import annotations

from mjx_peg.usage import UsageError

USAGE = """usage: mjx-peg bench BENCHMARK [OPTIONS]   (mjx-peg bench BENCHMARK --help)

benchmarks:
  env       env steps/s of the batched env step, per batch size
  train     wall-clock and env steps of a training run to a target success
  memory    bytes per env and per transition; the largest run that fits
  gym       Stable-Baselines3's DQN against ours on the Gymnasium env
  learner   gradient steps/s per network variant
  runtime   the interactive runtime's real-time factor and decision latency"""

BENCHMARKS = {
    "env": "benchmarks.env:env_main",
    "train": "benchmarks.train:main",
    "memory": "benchmarks.memory:main",
    "gym": "benchmarks.gym_peer:main",
    "learner": "benchmarks.learner:main",
    "runtime": "benchmarks.runtime:bench_main",
}
"""Each benchmark's `module:function`; the function takes the remaining argv, returns an exit status."""


def main(argv: list[str]) -> int:
    """benchmarks: `bench env|train|memory|gym|learner|runtime`

    `mjx-peg bench BENCHMARK ...`: dispatches to a benchmark (imported only when asked for).
    """
    import importlib

    if not argv:
        raise UsageError(USAGE)
    if argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    name, rest = argv[0], argv[1:]
    if name not in BENCHMARKS:
        names = list(BENCHMARKS)
        raise UsageError(
            f"unknown benchmark {name!r}; choose {', '.join(names[:-1])} or {names[-1]} (see mjx-peg bench --help)"
        )
    module, function = BENCHMARKS[name].split(":")
    return getattr(importlib.import_module(module), function)(rest)
