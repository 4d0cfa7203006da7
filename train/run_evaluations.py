"""A run's greedy evaluations: scheduled every `eval_every` epochs, logged, exported, printed.

An evaluation is launched on a copy of its epoch's params (the next epoch donates them),
before the host has read that epoch: it is sent to the devices at once, ahead of the next
epoch, and its result is read while that epoch runs. `Trainer.compile` returns while the
evaluation still compiles in a thread. An evaluation that falls due before it is compiled does
not stop training: it keeps its copy and runs, with the seed of its own epoch, as soon as the
program is ready; its record is the same, only later. The run's last evaluation waits for the
program.

Each evaluation's policy folders (`policy/`, and `best_policy/` when it is the best so far) are
written by one thread, in order, while training goes on; `wait_for_exports` blocks until they
are on disk, and a failed write raises at the next evaluation or there.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import pathlib
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp

from train.checkpoint import POLICY_FILE, export_policy
from train.evaluation import EvalResult
from train.logs import RunLog, eval_summary, format_eval_row
from train.loop import Trainer

BEST_POLICY_DIR = "best_policy"


def best_success(best_policy: pathlib.Path) -> float:
    """The greedy success of the run's best policy so far (-1 if none was exported)."""
    sidecar = best_policy / POLICY_FILE
    if not sidecar.is_file():
        return -1.0
    return float(json.loads(sidecar.read_text())["metadata"]["success_rate"])


@dataclasses.dataclass(frozen=True)
class Launch:
    """An evaluation launched (`RunEvaluations.launch`): copies, on the devices, of its epoch's
    params and counters, and its result there (None while its program compiles)."""

    epoch: int
    params: dict
    env_steps: jax.Array
    grad_steps: jax.Array
    result: EvalResult | None


@dataclasses.dataclass(frozen=True)
class _Due:
    """An evaluation that fell due: its epoch's counters and a copy of its params."""

    epoch: int
    env_steps: int
    due_seconds: float
    grad_steps: int
    loss: float
    epsilon: float
    rate: float
    last_epoch: int
    train_success: float | None
    params: dict
    result: EvalResult | None  # sent to the devices at launch, else None


class RunEvaluations:
    """The evaluations of one run (see the module docstring).

    `report(line)` receives each evaluation's console row (`train.logs.format_eval_row`) as it is recorded.
    """

    def __init__(
        self,
        trainer: Trainer,
        run_dir: pathlib.Path,
        log: RunLog,
        started: float,
        report: Callable[[str], None],
    ):
        self.trainer, self.config = trainer, trainer.config
        self.run_dir, self.log = run_dir, log
        self.started, self.report = started, report
        self.best_success = best_success(run_dir / BEST_POLICY_DIR)
        self.best_params = None
        """The params of `best_policy/` if this session exported it (a copy), else None."""
        self.best_epoch: int | None = None
        self.summary: dict = {}
        """The latest evaluation's summary (`train.logs.eval_summary`)."""
        self.reached_target = False
        """An evaluation reached `stop_at_success`."""
        self.deferred = 0
        """Evaluations that waited for the program while training went on."""
        self._waiting: list[_Due] = []
        self._exporter = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="policy-export")
        self._exports: list[concurrent.futures.Future] = []

    def launch(self, state, epoch: int) -> Launch:
        """Sends the evaluation of the state of `epoch` (`epoch` given, so that the state need
        not be read) to the devices, on copies that outlive the next epoch's donation; if its
        program still compiles, keeps the copies for `due`."""
        params = jax.tree.map(jnp.copy, state.learner.policy_params)
        result = None
        if not self.trainer.evaluation_compiling():
            result = self.trainer.evaluate(params, seed=self.config.seed + 1_000_003 * epoch)
        return Launch(epoch, params, jnp.copy(state.env_steps), jnp.copy(state.learner.grad_steps), result)

    def due(
        self, state, loss: float, epsilon: float, rate: float, last_epoch: int, train_success: float | None = None
    ) -> None:
        """An evaluation of `state` (a TrainState, or its `Launch`) falls due: its result is read
        now, or it waits for its program to compile (never at `last_epoch`, where the run ends).
        `train_success`: the training episodes' recent success rate (None: too few ended)."""
        launch = state if isinstance(state, Launch) else self.launch(state, int(state.epoch))
        wait = launch.epoch < last_epoch and launch.result is None and self.trainer.evaluation_compiling()
        self._waiting.append(
            _Due(
                epoch=launch.epoch,
                env_steps=int(launch.env_steps),
                due_seconds=time.perf_counter() - self.started,
                grad_steps=int(launch.grad_steps),
                loss=loss,
                epsilon=epsilon,
                rate=rate,
                last_epoch=last_epoch,
                train_success=train_success,
                params=launch.params,
                result=launch.result,
            )
        )
        self.deferred += int(wait)
        self.run_ready(block=not wait)

    def run_ready(self, block: bool = False) -> None:
        """Runs the waiting evaluations in order, if their program is compiled (or `block`)."""
        if self._waiting and (block or not self.trainer.evaluation_compiling()):
            waiting, self._waiting = self._waiting, []
            for due in waiting:
                self._evaluate(due)

    def wait_for_exports(self) -> None:
        """Blocks until every policy folder asked for is written; raises the first write's error."""
        exports, self._exports = self._exports, []
        for future in exports:
            future.result()

    def _export(self, path: pathlib.Path, params, metadata: dict) -> None:
        self._exports.append(self._exporter.submit(export_policy, path, params, self.config, metadata))

    def _raise_failed_exports(self) -> None:
        """Raises a finished write's error; forgets the writes that succeeded."""
        if any(future.done() and future.exception() for future in self._exports):
            self.wait_for_exports()
        self._exports = [future for future in self._exports if not future.done() or future.exception()]

    def _evaluate(self, due: _Due) -> None:
        cfg = self.config
        result = due.result
        if result is None:
            result = self.trainer.evaluate(due.params, seed=cfg.seed + 1_000_003 * due.epoch)
        result = self.trainer.to_host(result)
        self.summary = summary = eval_summary(result, cfg.env.start_positions)
        record = {
            "epoch": due.epoch,
            "env_steps": due.env_steps,
            "grad_steps": due.grad_steps,
            "loss": due.loss,
            "epsilon": due.epsilon,
            "wall_seconds": time.perf_counter() - self.started,  # when it ran
            "due_seconds": due.due_seconds,  # when training reached it (earlier if it waited)
            **summary,
        }
        self.log.evaluation(record)
        metadata = {k: record[k] for k in record if k != "per_position"}
        self._raise_failed_exports()
        on_host = jax.device_get(due.params)  # a copy: the next epoch donates the state's params
        self._export(self.run_dir / "policy", on_host, metadata)
        if summary["success_rate"] > self.best_success:
            self.best_success = summary["success_rate"]
            self._export(self.run_dir / BEST_POLICY_DIR, on_host, metadata)
            self.best_params, self.best_epoch = due.params, due.epoch  # a copy (`launch`)
        self.reached_target |= summary["success_rate"] >= cfg.stop_at_success
        self.report(
            format_eval_row(
                due.epoch, due.env_steps, due.rate, due.loss, summary, due.train_success, record["wall_seconds"]
            )
        )
