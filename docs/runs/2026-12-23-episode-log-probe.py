"""The host's work per epoch for `episodes.csv` (docs/benchmarks.md, "Host work per epoch"):
`RunLog.episodes` on epochs of 4 x 4096 env steps that finish about 160 and 1,800 episodes
(or ROLLOUT_STEPS x 4096).

    python3 docs/runs/2026-12-23-episode-log-probe.py [ROLLOUT_STEPS]
"""

import pathlib
import sys
import tempfile
import time
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
from train.logs import RunLog

ROLLOUT_STEPS, NUM_ENVS, EPOCHS, ROUNDS = int(sys.argv[1]) if len(sys.argv) > 1 else 4, 4096, 20, 15


def epoch_log(rng, finish_rate):
    shape = (ROLLOUT_STEPS, NUM_ENVS)
    return SimpleNamespace(
        finished=rng.random(shape) < finish_rate,
        episode_return=rng.normal(size=shape).astype(np.float32),
        episode_length=rng.integers(1, 100, shape).astype(np.int32),
        success=rng.random(shape) < 0.9,
        position=rng.integers(1, 4, shape).astype(np.int32),
    )


def main():
    rng = np.random.default_rng(0)
    log = RunLog(pathlib.Path(tempfile.mkdtemp()))
    for finish_rate in (0.01, 0.11):
        logs = [epoch_log(rng, finish_rate) for _ in range(EPOCHS)]
        rounds = []
        for _ in range(ROUNDS):
            tick = time.perf_counter()
            rows = [log.episodes(i, i * ROLLOUT_STEPS * NUM_ENVS, NUM_ENVS, one) for i, one in enumerate(logs)]
            rounds.append((time.perf_counter() - tick) / EPOCHS * 1e3)
        print(
            f"{np.mean([len(r) for r in rows]):.0f} episodes an epoch: median {np.median(rounds):.2f} ms "
            f"an epoch, best {min(rounds):.2f} ms ({ROUNDS} rounds of {EPOCHS} epochs)"
        )
    log.close()


if __name__ == "__main__":
    main()
