"""The run's logs: every finished training episode, and each evaluation, as they happen.

    episodes.csv   one row per finished training episode, in order (the paper's Fig. 2 c, d)
    eval.jsonl     one JSON object per evaluation
Both are flushed after every epoch. On resume, rows written after the restored epoch are
dropped, so the logs of a resumed run equal those of an uninterrupted one.
"""

from __future__ import annotations

import csv
import json
import pathlib
from typing import NamedTuple

import numpy as np

EPISODE_FIELDS = ("episode", "epoch", "env_step", "env", "return", "length", "success", "position")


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


class RunLog:
    """Appends episodes and evaluations to a run folder."""

    def __init__(self, run_dir: pathlib.Path, resume_epoch: int | None = None):
        self.episodes_path = run_dir / "episodes.csv"
        self.eval_path = run_dir / "eval.jsonl"
        if resume_epoch is None:
            with self.episodes_path.open("w", newline="") as f:
                csv.writer(f).writerow(EPISODE_FIELDS)
            self.eval_path.write_text("")
            self.num_episodes = 0
        else:
            self.num_episodes = self._truncate(resume_epoch)
        self._episodes = self.episodes_path.open("a", newline="")
        self._eval = self.eval_path.open("a")

    def _truncate(self, epoch: int) -> int:
        with self.episodes_path.open(newline="") as f:
            rows = [row for row in csv.DictReader(f) if int(row["epoch"]) <= epoch]
        with self.episodes_path.open("w", newline="") as f:
            writer = csv.DictWriter(f, EPISODE_FIELDS)
            writer.writeheader()
            writer.writerows(rows)
        evals = [line for line in self.eval_path.read_text().splitlines() if line.strip()]
        evals = [line for line in evals if json.loads(line)["epoch"] <= epoch]
        self.eval_path.write_text("".join(line + "\n" for line in evals))
        return len(rows)

    def episodes(self, epoch: int, first_env_step: int, num_envs: int, log) -> list[Episode]:
        """Writes the episodes an epoch finished; returns their rows.

        Column by column: on a GPU an epoch of 4096 envs can finish 1,800 episodes, and the
        csv module's loop over their rows took a third as long as the epoch's device work.
        """
        steps, envs = np.nonzero(np.asarray(log.finished))  # of (rollout_steps, num_envs)
        count = len(steps)

        def column(values, dtype):  # the finished episodes' values, as Python numbers
            return np.asarray(values)[steps, envs].astype(dtype).tolist()

        columns = (
            range(self.num_episodes, self.num_episodes + count),
            [epoch] * count,
            (first_env_step + (steps + 1) * num_envs).tolist(),
            envs.tolist(),
            column(log.episode_return, np.float64),
            column(log.episode_length, np.int64),
            column(log.success, np.int64),  # 0 or 1
            column(log.position, np.int64),
        )
        self.num_episodes += count
        # As csv.writer writes them: str of each field, "\r\n" after each row.
        text = zip(*(map(str, values) for values in columns), strict=True)
        self._episodes.write("".join(",".join(fields) + "\r\n" for fields in text))
        self._episodes.flush()
        return list(map(Episode, *columns))

    def evaluation(self, record: dict) -> None:
        self._eval.write(json.dumps(record, sort_keys=True) + "\n")
        self._eval.flush()

    def close(self) -> None:
        self._episodes.close()
        self._eval.close()


def eval_summary(result, positions=(1, 2, 3)) -> dict:
    """Aggregates an EvalResult: overall and per start position."""
    success = np.asarray(result.success, bool)
    position = np.asarray(result.position)

    def stats(mask):
        n = int(mask.sum())
        if n == 0:
            return {"episodes": 0}
        return {
            "episodes": n,
            "success_rate": float(success[mask].mean()),
            "mean_length": float(np.asarray(result.length)[mask].mean()),
            "mean_return": float(np.asarray(result.episode_return)[mask].mean()),
            "final_distance_mm": float(np.asarray(result.final_distance_mm)[mask].mean()),
            "final_angle_deg": float(np.asarray(result.final_angle_deg)[mask].mean()),
        }

    summary = stats(np.ones_like(success))
    summary["per_position"] = {str(p): stats(position == p) for p in positions}
    failed = ~success
    looped = np.asarray(result.looped, bool) & failed
    summary["failures_looping"] = float(looped.sum() / failed.sum()) if failed.any() else 0.0
    return summary


EVAL_ROW_HEADER = (
    f"{'epoch':>6} {'env steps':>10} {'steps/s':>8} {'loss':>7} {'greedy':>7} {'train':>6} "
    f"{'length':>6} {'d mm':>5} {'angle':>5} {'time':>7}"
)
"""The header of the evaluation rows `mjx-peg train` prints (80 columns)."""


def format_eval_row(
    epoch: int, env_steps: int, rate: float, loss: float, summary: dict, train_success: float | None, seconds: float
) -> str:
    """One evaluation as a row under `EVAL_ROW_HEADER`; training success "-" where too few
    episodes ended to mean something (`train_success` None)."""
    train = "-" if train_success is None else f"{train_success:.0%}"
    return (
        f"{epoch:>6} {env_steps:>10} {rate:>8.0f} {loss:>7.4f} {summary['success_rate']:>7.1%} {train:>6} "
        f"{summary['mean_length']:>6.1f} {summary['final_distance_mm']:>5.1f} {summary['final_angle_deg']:>5.1f} "
        f"{seconds:>5.0f} s"
    )


def format_eval_table(summary: dict) -> str:
    """A fixed-width table of an evaluation summary."""
    header = f"{'position':>8} {'episodes':>8} {'success':>8} {'length':>7} {'return':>8} {'d (mm)':>7} {'angle':>6}"
    lines = [header]
    rows = [(p, s) for p, s in summary["per_position"].items()] + [("all", summary)]
    for name, s in rows:
        if s["episodes"] == 0:
            continue
        lines.append(
            f"{name:>8} {s['episodes']:>8} {s['success_rate']:>8.1%} {s['mean_length']:>7.1f} "
            f"{s['mean_return']:>8.1f} {s['final_distance_mm']:>7.1f} {s['final_angle_deg']:>6.1f}"
        )
    if "failures_looping" in summary and summary["success_rate"] < 1.0:
        lines.append(f"failed episodes that end in a loop: {summary['failures_looping']:.0%}")
    return "\n".join(lines)
