"""Goals 1 and 4 of [perf]: the compile's order and XLA's autotuning per program, cold.

One run of `docs/runs/2026-12-24-low-replay.py`'s VARIANT (the `gpu-sample-rich` preset with
the Pallas kernel, stopped at the first greedy evaluation at or above 95%), with the programs
compiled as ARM says, and one JSON line: the first epoch, the time to 95%, the start's timeline
(`RunResult.timeline`) and the evaluations that waited for their program.

    python3 docs/runs/2026-12-25-compile-arms.py ARM VARIANT [SEED]

ARM: "base" (the code's defaults: on a GPU the evaluation traced and compiled first),
"staged" (the evaluation traced where the code traces it, but compiled only once collect and
learn are compiled, so that the first epoch's programs have the host's cores to themselves; the
first evaluations then wait for their program), "collect-first" (`Trainer.compile`'s
`evaluation_first=False`: the evaluation traced after the training programs) or
"staged-collect-first" (both).
"""

from __future__ import annotations

import importlib
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
low_replay = importlib.import_module("2026-12-24-low-replay")  # sets MJX_PEG_COMPILE_CACHE=off

import concurrent.futures  # noqa: E402
import threading  # noqa: E402

import jax  # noqa: E402

from train import loop  # noqa: E402
from train.loop import Trainer  # noqa: E402

ARMS = {  # (evaluation_first, staged)
    "base": (None, False),
    "staged": (None, True),
    "collect-first": (False, False),
    "staged-collect-first": (False, True),
}


class StagedPool(concurrent.futures.ThreadPoolExecutor):
    """`Trainer.compile`'s pool, with the evaluation's compile held back until collect's and
    learn's are done (`compile` submits `compile_one(name, lowered, program)`)."""

    def __init__(self, workers: int):
        super().__init__(workers)
        self._training: dict[str, concurrent.futures.Future] = {}
        self._held = None

    def submit(self, fn, name, *args):
        if name.startswith("evaluate"):
            outer = concurrent.futures.Future()
            self._held = (outer, fn, name, args)
            self._release()
            return outer
        future = super().submit(fn, name, *args)
        if name in ("collect", "learn"):
            self._training[name] = future
            self._release()
        return future

    def _release(self) -> None:
        if self._held is None or len(self._training) < 2:
            return
        (outer, fn, name, args), self._held = self._held, None
        training = list(self._training.values())

        def compile_after_training():
            concurrent.futures.wait(training)
            try:
                outer.set_result(fn(name, *args))
            except BaseException as error:  # handed to whoever waits for the evaluation
                outer.set_exception(error)

        threading.Thread(target=compile_after_training, daemon=True).start()


def compile_as(evaluation_first: bool | None, staged: bool) -> None:
    """`Trainer.compile` with the evaluation's place in the order given and, if `staged`, a
    `StagedPool` (train.loop's pool swapped for the call only)."""
    compile_programs = Trainer.compile

    def arm(self, *args, **kwargs):
        futures = loop.concurrent.futures
        original = futures.ThreadPoolExecutor
        if staged:
            futures.ThreadPoolExecutor = StagedPool
        try:
            return compile_programs(self, *args, evaluation_first=evaluation_first, **kwargs)
        finally:
            futures.ThreadPoolExecutor = original

    Trainer.compile = arm


def main() -> None:
    arm, name = sys.argv[1], sys.argv[2]
    seed = int(sys.argv[3]) if len(sys.argv) > 3 else 1
    compile_as(*ARMS[arm])
    result, evals, reached, wall = low_replay.train_to_95(low_replay.variant(name, seed))
    print(
        json.dumps(
            {
                "arm": arm,
                "variant": name,
                "seed": seed,
                "device": jax.devices()[0].device_kind,
                "first_epoch_s": round(result.first_epoch_seconds, 2),
                "seconds_to_95": round(reached["wall_seconds"], 2) if reached else None,
                "env_steps_to_95_M": round(reached["env_steps"] / 1e6, 3) if reached else None,
                "deferred_evaluations": result.deferred_evaluations,
                "timeline": {key: round(value, 2) for key, value in result.timeline.items()},
                "successes": [round(e["success_rate"], 3) for e in evals],
                "wall_s": round(wall, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
