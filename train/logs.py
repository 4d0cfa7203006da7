"""The run's logs: every finished training episode, and each evaluation, as they happen.

    episodes.csv   one row per finished training episode, in order (the paper's Fig. 2 c, d)
    eval.jsonl     one JSON object per evaluation
An epoch's episodes are written by a thread, in order, while training goes on (`flush` waits
for them; the run does before each checkpoint); each evaluation is flushed as it is recorded.
On resume, rows written after the restored epoch are dropped, so the logs of a resumed run
equal those of an uninterrupted one.
"""

from __future__ import annotations

import concurrent.futures
import csv
import json
import pathlib

import numpy as np

EPISODE_FIELDS = ("episode", "epoch", "env_step", "env", "return", "length", "success", "position")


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
        self._writer = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="episodes-csv")
        self._writes: list[concurrent.futures.Future] = []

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

    def episodes(self, epoch: int, first_env_step: int, num_envs: int, log) -> np.ndarray:
        """Appends the episodes an epoch finished to episodes.csv, in a thread; returns their
        success (0 or 1), in order.

        On a GPU an epoch of 32 x 4096 env steps can finish 14,000 episodes, and formatting
        their rows takes the host about as long as the epoch takes the device: in the epoch
        loop's thread it would hold up the next epoch.
        """
        self._raise_failed_write()
        steps, envs = np.nonzero(np.asarray(log.finished))  # of (rollout_steps, num_envs)
        values = tuple(
            np.asarray(column)[steps, envs]
            for column in (log.episode_return, log.episode_length, log.success, log.position)
        )
        first_episode, self.num_episodes = self.num_episodes, self.num_episodes + len(steps)
        args = (first_episode, epoch, first_env_step, num_envs, steps, envs, values)
        self._writes.append(self._writer.submit(self._write_episodes, *args))
        return values[2].astype(np.int64)

    def _write_episodes(self, first_episode, epoch, first_env_step, num_envs, steps, envs, values) -> None:
        """Column by column, as csv.writer writes them: str of each field, "\\r\\n" after each row
        (the csv module's loop over the rows takes several times as long)."""
        episode_return, length, success, position = values
        count = len(steps)
        columns = (
            range(first_episode, first_episode + count),
            [epoch] * count,
            (first_env_step + (steps + 1) * num_envs).tolist(),
            envs.tolist(),
            episode_return.astype(np.float64).tolist(),
            length.astype(np.int64).tolist(),
            success.astype(np.int64).tolist(),  # 0 or 1
            position.astype(np.int64).tolist(),
        )
        text = zip(*(map(str, column) for column in columns), strict=True)
        self._episodes.write("".join(",".join(fields) + "\r\n" for fields in text))
        self._episodes.flush()

    def _raise_failed_write(self) -> None:
        """Raises a finished write's error; forgets the writes that succeeded."""
        if any(write.done() and write.exception() for write in self._writes):
            self.flush()
        self._writes = [write for write in self._writes if not write.done()]

    def flush(self) -> None:
        """Blocks until every episode asked for is in episodes.csv; raises the first write's error."""
        writes, self._writes = self._writes, []
        for write in writes:
            write.result()

    def evaluation(self, record: dict) -> None:
        self._eval.write(json.dumps(record, sort_keys=True) + "\n")
        self._eval.flush()

    def close(self) -> None:
        """Writes the episodes asked for, then closes both files."""
        try:
            self.flush()
        finally:
            self._writer.shutdown()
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
