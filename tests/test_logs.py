"""episodes.csv as `RunLog.episodes` writes it, against a plain loop over the rows with csv.writer."""

import csv
import io
from types import SimpleNamespace
from typing import NamedTuple

import numpy as np

from train.logs import EPISODE_FIELDS, RunLog


class Episode(NamedTuple):
    """A finished training episode: a row of episodes.csv, in the order of `EPISODE_FIELDS`."""

    episode: int
    epoch: int
    env_step: int  # the env steps of the run (all envs together) when it ended
    env: int
    episode_return: float  # Eq. 1's ("return")
    length: int
    success: int  # 0 or 1
    position: int


def epoch_logs(rng, rollout_steps: int, num_envs: int, finish_rate: float):
    """An epoch's log (each (rollout_steps, num_envs)), as `Trainer.epoch` returns it on the host."""
    shape = (rollout_steps, num_envs)
    return SimpleNamespace(
        finished=rng.random(shape) < finish_rate,
        episode_return=(rng.normal(size=shape) * 300).astype(np.float32),
        episode_length=rng.integers(1, 101, shape).astype(np.int32),
        success=rng.random(shape) < 0.8,
        position=rng.integers(1, 4, shape).astype(np.int32),
    )


def reference_rows(first_episode, epoch, first_env_step, num_envs, log):
    """The finished episodes one at a time, in time-then-env order."""
    rows = []
    for t, e in zip(*np.nonzero(log.finished), strict=True):
        rows.append(
            Episode(
                episode=first_episode + len(rows),
                epoch=epoch,
                env_step=first_env_step + (int(t) + 1) * num_envs,
                env=int(e),
                episode_return=float(log.episode_return[t, e]),
                length=int(log.episode_length[t, e]),
                success=int(bool(log.success[t, e])),
                position=int(log.position[t, e]),
            )
        )
    return rows


def test_episodes_csv_equals_the_csv_modules_rows(tmp_path):
    rng = np.random.default_rng(3)
    rollout_steps, num_envs = 4, 96
    log = RunLog(tmp_path)
    expected = io.StringIO(newline="")
    writer = csv.writer(expected)
    writer.writerow(EPISODE_FIELDS)
    episodes = 0
    try:
        # the last epoch finishes nothing; one finishes every episode at every step
        for epoch, rate in enumerate((0.05, 0.3, 1.0, 0.0), start=1):
            epoch_log = epoch_logs(rng, rollout_steps, num_envs, rate)
            first_env_step = (epoch - 1) * rollout_steps * num_envs
            successes = log.episodes(epoch, first_env_step, num_envs, epoch_log)
            reference = reference_rows(episodes, epoch, first_env_step, num_envs, epoch_log)
            assert successes.tolist() == [row.success for row in reference]
            writer.writerows(reference)
            episodes += len(reference)
        assert log.num_episodes == episodes > rollout_steps * num_envs
        log.flush()  # written in a thread: complete once flushed
        assert (tmp_path / "episodes.csv").read_bytes() == expected.getvalue().encode()
    finally:
        log.close()
    assert (tmp_path / "episodes.csv").read_bytes() == expected.getvalue().encode()
