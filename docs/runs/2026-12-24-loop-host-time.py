"""Goal 3 of [perf]: where the training loop's time goes on the host, epoch by epoch.

Trains a variant of `gpu-sample-rich` (docs/runs/2026-12-24-low-replay.py's VARIANT, default
r32g16) for EPOCHS epochs, cold, with no early stop, and times the loop's host calls: sending an
epoch (`Trainer.epoch`), waiting for its log (`Trainer.to_host`), writing its episodes
(`RunLog.episodes`) and the evaluations (`RunEvaluations._evaluate`). With MODE "no-csv" the
episodes are not written (their success column only): the loop's rate if the episode log cost
nothing. Prints one JSON line: the medians and sums after the first 20 epochs, and the env
steps/s between the second evaluation and the last against the env alone.

    python3 docs/runs/2026-12-24-loop-host-time.py [VARIANT] [EPOCHS] [MODE]
"""

from __future__ import annotations

import collections
import dataclasses
import importlib.util
import json
import os
import pathlib
import sys
import tempfile
import time

os.environ.setdefault("MJX_PEG_COMPILE_CACHE", "off")

import jax
import numpy as np

from benchmarks.train import env_only_rate
from mjx_peg import make_env
from train import logs, run, run_evaluations
from train.loop import Trainer

spec = importlib.util.spec_from_file_location(
    "low_replay", pathlib.Path(__file__).with_name("2026-12-24-low-replay.py")
)
low_replay = importlib.util.module_from_spec(spec)
spec.loader.exec_module(low_replay)

times: dict[str, list[float]] = collections.defaultdict(list)
counts: list[int] = []


def timed(name, fn):
    def wrapper(*args, **kwargs):
        tick = time.perf_counter()
        out = fn(*args, **kwargs)
        times[name].append(time.perf_counter() - tick)
        return out

    return wrapper


def main() -> None:
    name = sys.argv[1] if len(sys.argv) > 1 else "r32g16"
    epochs = int(sys.argv[2]) if len(sys.argv) > 2 else 150
    mode = sys.argv[3] if len(sys.argv) > 3 else "csv"
    config = low_replay.variant(name, 1)
    config = dataclasses.replace(config, stop_at_success=1.1, total_env_steps=epochs * config.steps_per_epoch)

    class TimedTrainer(Trainer):
        epoch = timed("send", Trainer.epoch)

        def to_host(self, tree):
            name = "read log" if hasattr(tree, "finished") else "read other"
            return timed(name, Trainer.to_host)(tree)

    episodes = logs.RunLog.episodes

    def write_episodes(self, epoch, first_env_step, num_envs, log):
        if mode == "no-csv":
            successes = np.asarray(log.success)[np.asarray(log.finished)].astype(np.int64)
        else:
            successes = episodes(self, epoch, first_env_step, num_envs, log)
        counts.append(len(successes))
        return successes

    run.Trainer = TimedTrainer
    logs.RunLog.episodes = timed("episodes", write_episodes)
    run_evaluations.RunEvaluations._evaluate = timed("evaluate", run_evaluations.RunEvaluations._evaluate)
    run_dir = os.path.join(tempfile.mkdtemp(prefix="loop-host-"), "run")
    started = time.perf_counter()
    run.run_training(config, run_dir, progress=False)
    wall = time.perf_counter() - started
    with open(os.path.join(run_dir, "eval.jsonl")) as lines:
        evals = [json.loads(line) for line in lines if line.strip()]
    first, last = evals[1], evals[-1]
    steady = (last["env_steps"] - first["env_steps"]) / (last["due_seconds"] - first["due_seconds"])
    seconds_per_epoch = (last["due_seconds"] - first["due_seconds"]) / (last["epoch"] - first["epoch"])
    env_rate = env_only_rate(make_env(config.env), config.num_envs)
    skip = 20
    summary = {
        name: {"median_ms": round(1e3 * float(np.median(v[skip:])), 2), "sum_s": round(float(np.sum(v[skip:])), 3)}
        for name, v in times.items()
        if len(v) > skip
    }
    summary.update(
        {name: {"sum_s": round(float(np.sum(v)), 3), "n": len(v)} for name, v in times.items() if len(v) <= skip}
    )
    print(
        json.dumps(
            {
                "variant": name,
                "mode": mode,
                "device": jax.devices()[0].device_kind,
                "epochs": epochs,
                "episodes_per_epoch_median": int(np.median(counts[skip:])),
                "episodes_per_epoch_max": int(np.max(counts)),
                "host": summary,
                "ms_per_epoch_between_evaluations": round(1e3 * seconds_per_epoch, 2),
                "steady_env_steps_per_s_M": round(steady / 1e6, 3),
                "env_only_M": round(env_rate / 1e6, 3),
                "share": round(steady / env_rate, 3),
                "wall_s": round(wall, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
