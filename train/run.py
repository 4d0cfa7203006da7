"""A training run: the outer loop in Python around the jitted epoch, with its side effects.

This is where purity ends: logs, checkpoints, the progress bar and the NaN guard.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import signal
import threading
import time

import jax
import numpy as np
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from train.algorithm import Algorithm
from train.checkpoint import CONFIG_FILE, RunCheckpoints, config_to_dict, write_json_atomic
from train.config import TrainConfig
from train.evaluation import random_policy_success
from train.logs import EVAL_ROW_HEADER, RunLog, eval_summary
from train.loop import Trainer
from train.program_store import ProgramStore
from train.run_dir import RunLock, check_memory, set_aside_incomplete_run
from train.run_evaluations import RunEvaluations

MIN_TRAIN_EPISODES = 100
"""Training success is shown over the last 200 finished episodes, once there are at least this many."""
BASELINE_SEED = 7
"""Offset to the run's seed of the episodes of the random baseline and of the best policy's second grading."""


class TrainingError(RuntimeError):
    """Training stopped on a numerical problem; the last good checkpoint is kept."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl+C (SIGINT) stopped the run; the message says which checkpoint holds its state."""


@dataclasses.dataclass
class RunResult:
    run_dir: pathlib.Path
    final_eval: dict
    random_success: float | None
    """Success rate of the random policy on `random_episodes` episodes, if asked for."""
    random_episodes: int
    env_steps: int
    wall_seconds: float
    epochs: int
    compile_seconds: dict[str, float] = dataclasses.field(default_factory=dict)
    """Seconds of `Trainer.compile`: "lower" (tracing) and each program's XLA compilation."""
    deferred_evaluations: int = 0
    """Evaluations that fell due while their program compiled, and ran later (`RunEvaluations`)."""
    best_epoch: int | None = None
    """The epoch of `best_policy/`, if this session exported it."""
    best_regraded: dict | None = None
    """`best_policy/` evaluated again (`train.logs.eval_summary`), on the random baseline's
    episodes: fresh to it, and an unbiased figure of the policy the run selected."""
    first_epoch_seconds: float | None = None
    """Seconds from the start of `run_training` to the end of this session's first epoch (its
    log read on the host); None if it ran none."""
    timeline: dict[str, float] = dataclasses.field(default_factory=dict)
    """Seconds from the start of `run_training` at which each part of the start ended, in order:
    "trainer" (built), "<program> traced" and "<program> compiled" for each program of
    `Trainer.compile` (its tracing or loading, then its XLA compilation, which may first wait
    for one of `compile`'s workers), "ready" (`compile` returned) and "first epoch" (as
    `first_epoch_seconds`)."""


def _has_complete_checkpoint(run_dir: pathlib.Path) -> bool:
    if not (run_dir / "checkpoints").is_dir():
        return False
    with RunCheckpoints(run_dir, 1) as checkpoints:
        return checkpoints.latest_epoch() is not None


def _run_config(run_dir: pathlib.Path, config: TrainConfig, resume: bool) -> TrainConfig:
    """The run's config: its own config.json on resume, else `config` (nothing is written yet).

    A folder that holds a run with a complete checkpoint is refused for a fresh run (it would
    mix two runs' logs); one whose run never completed a checkpoint cannot be resumed.
    """
    config_path = run_dir / CONFIG_FILE
    if resume:
        if not _has_complete_checkpoint(run_dir):
            raise FileNotFoundError(
                f"run dir {run_dir}: no complete checkpoint to resume from; run without --resume to "
                "start afresh there (its files are kept in a previous-<time>/ folder)"
            )
        from train.checkpoint import train_config_from_dict

        try:
            return train_config_from_dict(json.loads(config_path.read_text()))
        except (ValueError, TypeError, KeyError) as error:
            raise ValueError(f"{config_path}: {error}") from None
    if (config_path.exists() or (run_dir / "checkpoints").exists()) and _has_complete_checkpoint(run_dir):
        raise FileExistsError(f"run dir {run_dir} already holds a run: pass --resume, or choose another --run-dir")
    return config


def _start_fresh(run_dir: pathlib.Path, config: TrainConfig) -> None:
    """Writes a fresh run's config.json; an earlier run's files that cannot be resumed go to previous-<time>/."""
    config_path = run_dir / CONFIG_FILE
    if config_path.exists() or (run_dir / "checkpoints").exists():
        moved = set_aside_incomplete_run(run_dir)
        print(f"mjx-peg train: {run_dir} held a run with no complete checkpoint; its files are now in {moved}")
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(config_path, config_to_dict(config))


def envs_line(config: TrainConfig, num_devices: int) -> str:
    """The run header's line on the envs: how many, on which devices, and the Pallas kernel if
    it draws their frames (interpreted, so slow, off a GPU)."""
    backend = jax.default_backend()
    line = f"{config.num_envs} envs on {num_devices} {backend} device(s)"
    if config.env.render.kernel == "pallas":
        line += ", frames by the Pallas kernel" + ("" if backend == "gpu" else " (interpreted off a GPU)")
    return line


def _still_compiling(compile_seconds: dict[str, float], eval_envs: int) -> str | None:
    """The line that says which programs `Trainer.compile` left compiling (None: none)."""
    learn, evaluation = "learn" not in compile_seconds, f"evaluate-{eval_envs}" not in compile_seconds
    if learn and evaluation:
        return "the learn and evaluation programs compile while training starts"
    if learn:
        return "the learn program compiles while training starts"
    if evaluation:
        return "the evaluation's program compiles while training starts"
    return None


def run_training(
    config: TrainConfig,
    run_dir: str | pathlib.Path,
    resume: bool = False,
    progress: bool = True,
    stop_after_epochs: int | None = None,
    random_baseline: bool = False,
    algorithm: Algorithm | None = None,
) -> RunResult:
    """Trains, logging to and checkpointing in `run_dir`.

    Args:
        config: the run's config (ignored on resume: the run's own config.json is used).
        run_dir: the run folder; a new run refuses a folder that already holds one.
        resume: continue from the latest full checkpoint in `run_dir`.
        progress: show a progress bar.
        stop_after_epochs: stop early after this many epochs in total (for tests).
        random_baseline: also measure the random policy's success on `eval_envs` fresh episodes,
            with the evaluation's compiled program (`random_policy_success`).
        algorithm: the learner (`train.algorithm`; default: Double DQN of `config`). Its
            policy's params are exported as a `train.networks.QNetwork` of `config.network`.
    """
    started = time.perf_counter()
    if jax.process_count() > 1:
        raise RuntimeError(
            f"run_training: {jax.process_count()} processes; a run writes its logs, checkpoints and policy "
            "from one process. Under jax.distributed, drive train.loop.Trainer directly (tests/test_distributed.py)"
        )
    run_dir = pathlib.Path(run_dir)
    if resume and not (run_dir / CONFIG_FILE).is_file():
        raise FileNotFoundError(f"run dir {run_dir}: nothing to resume (no {CONFIG_FILE})")
    with RunLock(run_dir):  # one writer per folder, for the whole run
        return _run_locked(config, run_dir, resume, progress, stop_after_epochs, random_baseline, algorithm, started)


def _run_locked(config, run_dir, resume, progress, stop_after_epochs, random_baseline, algorithm, started) -> RunResult:
    config = _run_config(run_dir, config, resume)
    trainer = Trainer(config, algorithm=algorithm)
    trainer_built = time.perf_counter()
    replay_bytes = trainer.replay.capacity * trainer.replay.bytes_per_transition()
    memory = check_memory(replay_bytes, trainer.mesh.devices.ravel()[0])  # MemoryError before allocating
    if not resume:
        _start_fresh(run_dir, config)
    with RunCheckpoints(run_dir, config.keep_checkpoints) as checkpoints:  # waits for the last save
        resume_epoch = checkpoints.latest_epoch() if resume else None
        if resume and resume_epoch is None:
            raise FileNotFoundError(f"run dir {run_dir}: no complete checkpoint to resume from")
        if resume_epoch is not None:  # before minutes of compiling
            checkpoints.check_matches(resume_epoch, trainer.initial_shapes(), run_dir / CONFIG_FILE)
        devices = trainer.mesh.devices.ravel()
        for line in (
            f"mjx-peg train: run folder {run_dir}",
            envs_line(config, len(devices)),
            f"{config.num_epochs} epochs, each {config.steps_per_epoch} env steps and {config.updates_per_epoch} "
            "gradient steps",
            f"replay: {trainer.replay.capacity} transitions, {replay_bytes / 2**20:.1f} MiB ({memory})",
            f"greedy evaluation: {config.eval_envs} episodes every {config.eval_every} epochs",
            "compiling the training programs (init, collect, learn) ...",
        ):
            print(line, flush=True)
        store = ProgramStore.beside_compile_cache(config, devices)
        compile_seconds = trainer.compile(config.eval_envs, store=store)  # the evaluation's goes on in a thread
        ready = time.perf_counter()
        state = trainer.init()
        if resume_epoch is not None:
            state = checkpoints.restore(resume_epoch, trainer.abstract_state(state))
        log = RunLog(run_dir, resume_epoch)
        seconds = dict(compile_seconds)
        tracing = seconds.pop("lower", 0.0)
        programs = ", ".join(f"{name} {value:.0f} s" for name, value in seconds.items())
        traced = f"tracing {tracing:.0f} s"
        if store is not None and store.loaded:
            traced = f"{len(store.loaded)} traced programs loaded in {tracing:.1f} s"
        print(f"compiled in {time.perf_counter() - started:.0f} s ({programs}; {traced})", flush=True)
        still_compiling = _still_compiling(compile_seconds, config.eval_envs)
        if still_compiling:
            print(still_compiling, flush=True)
        last_epoch = config.num_epochs if stop_after_epochs is None else min(stop_after_epochs, config.num_epochs)
        epoch = int(state.epoch)
        print(EVAL_ROW_HEADER, flush=True)
        with Progress(
            TextColumn("[bold]train"),
            BarColumn(bar_width=20),
            MofNCompleteColumn(),
            TextColumn("epochs {task.fields[rate]:>6.0f} steps/s"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            disable=not progress,
        ) as bar:
            task = bar.add_task("train", total=last_epoch, completed=epoch, rate=0.0)

            def report(line: str) -> None:
                bar.console.print(line, highlight=False)

            evaluations = RunEvaluations(trainer, run_dir, log, started, report)
            at = {"state": state, "epoch": epoch, "first_epoch_done": None}
            try:
                with _StopOnInterrupt() as stop:
                    last_epoch = _epochs(
                        trainer, at, last_epoch, config, log, checkpoints, evaluations, bar, task, stop
                    )
            except KeyboardInterrupt:
                evaluations.wait_for_exports()
                raise _interrupted(checkpoints, log, at["epoch"], at["state"]) from None
            state, epoch = at["state"], at["epoch"]
            evaluations.run_ready(block=True)
            evaluations.wait_for_exports()
        log.flush()
        if checkpoints.latest_epoch() != epoch:
            checkpoints.save(epoch, state)
        log.close()
    random_success = None
    if random_baseline:
        random_success = random_policy_success(
            trainer, config.seed + BASELINE_SEED, config.eval_envs, params=state.learner.policy_params
        )
    best_regraded = None
    if evaluations.best_params is not None:  # graded again on fresh episodes: its own figure was the best of several
        result = trainer.evaluate(evaluations.best_params, seed=config.seed + BASELINE_SEED)
        best_regraded = eval_summary(trainer.to_host(result), config.env.start_positions)
    wall_seconds = time.perf_counter() - started
    return RunResult(
        run_dir=run_dir,
        final_eval=evaluations.summary,
        random_success=random_success,
        random_episodes=config.eval_envs,
        env_steps=int(state.env_steps),
        wall_seconds=wall_seconds,
        epochs=epoch,
        compile_seconds=compile_seconds,
        deferred_evaluations=evaluations.deferred,
        best_epoch=evaluations.best_epoch,
        best_regraded=best_regraded,
        first_epoch_seconds=None if at["first_epoch_done"] is None else at["first_epoch_done"] - started,
        timeline=_timeline(trainer, started, trainer_built, ready, at["first_epoch_done"]),
    )


def _timeline(trainer: Trainer, started: float, built: float, ready: float, first_epoch_done) -> dict[str, float]:
    """`RunResult.timeline`, from the `time.perf_counter()`s of the start, sorted by time."""
    timeline = {"trainer": built - started}
    for name, (traced, compiled) in trainer.compile_timeline.items():
        timeline[f"{name} traced"] = traced - started
        if compiled is not None:
            timeline[f"{name} compiled"] = compiled - started
    timeline["ready"] = ready - started
    if first_epoch_done is not None:
        timeline["first epoch"] = first_epoch_done - started
    return dict(sorted(timeline.items(), key=lambda item: item[1]))


def _interrupted(checkpoints, log, epoch: int, state) -> TrainingInterrupted:
    """Ctrl+C: the last finished epoch's state saved (unless the interrupted epoch consumed it)."""
    saved = checkpoints.latest_epoch()
    log.flush()  # the episodes up to the checkpoint, before it
    if saved != epoch:
        try:
            checkpoints.save(epoch, state)
            saved = checkpoints.latest_epoch()
        except (RuntimeError, ValueError):  # a second Ctrl+C mid-epoch: its buffers were donated
            pass
    log.close()
    where = f"the checkpoint of epoch {saved}" if saved is not None else "no checkpoint yet"
    return TrainingInterrupted(f"interrupted at epoch {epoch}; {where} in {checkpoints.directory}; --resume goes on")


class _StopOnInterrupt:
    """While active (in the main thread), Ctrl+C asks the epoch loop to stop after the epoch in
    flight, whose state is then whole; a second Ctrl+C interrupts at once."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> _StopOnInterrupt:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc_info) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


@dataclasses.dataclass
class _Flight:
    """An epoch sent to the devices whose log the host has not read yet."""

    state: object
    log: object
    first_env_step: int
    sent: float  # time.perf_counter() when it was sent

    @classmethod
    def send(cls, trainer, state, first_env_step: int) -> _Flight:
        """Sends the epoch after `state` (which it donates) without waiting for `state`: its env
        steps, `first_env_step`, are counted on the host."""
        sent = time.perf_counter()
        state, log = trainer.epoch(state, first_env_step)
        return cls(state, log, first_env_step, sent)


def _epochs(trainer, at: dict, last_epoch, config, log, checkpoints, evaluations, bar, task, stop) -> int:
    """The epoch loop, from `at["state"]` to `last_epoch`; returns the last epoch (an early stop's).

    The next epoch goes to the devices before the host reads an epoch's log, so they never wait
    for the host's bookkeeping (the log, the progress bar, an evaluation's record), except after
    the epochs whose state the host needs (checkpoints, the last epoch) and while the learn
    program compiles. An evaluation is sent before the next epoch, on a copy of its params; the
    host reads its result while that epoch runs. When it reaches `stop_at_success`, the run
    stops after the epoch in flight, if one is. `at` holds the last finished epoch's state and
    number at every moment, so that an interrupt leaves them for `_interrupted` (and
    `at["first_epoch_done"]` the time.perf_counter() when the first epoch's log was read); a
    Ctrl+C (`stop.requested`) ends the loop after the epochs in flight, as a KeyboardInterrupt.
    """
    recent_success = np.zeros(0, np.int64)  # of the last 200 training episodes
    flight, finished_at = None, 0.0
    env_steps = int(at["state"].env_steps)  # then counted on the host: reading the state would wait for its epoch
    while at["epoch"] < last_epoch:
        if flight is None:
            if stop.requested:
                raise KeyboardInterrupt
            flight = _Flight.send(trainer, at["state"], env_steps)
        epoch = at["epoch"] + 1
        env_steps = flight.first_env_step + config.steps_per_epoch
        evaluation_due = epoch % config.eval_every == 0 or (epoch == last_epoch and not evaluations.reached_target)
        checkpoint_due = epoch % config.checkpoint_every == 0 or epoch == last_epoch
        ahead = not (checkpoint_due or stop.requested or trainer.learn_compiling())
        # Launched before the next epoch donates the state: the devices run it first.
        evaluation = evaluations.launch(flight.state, epoch) if evaluation_due else None
        following = _Flight.send(trainer, flight.state, env_steps) if ahead else None
        epoch_log = trainer.to_host(flight.log)
        state = flight.state
        at.update(state=state, epoch=epoch)  # donated if `following` was sent: a second Ctrl+C then saves nothing
        loss = float(epoch_log.metrics.loss)
        if bool(epoch_log.learning) and not math.isfinite(loss):
            evaluations.run_ready(block=True)  # those that waited hold good params: export them
            evaluations.wait_for_exports()
            raise TrainingError(
                f"loss is {loss} at epoch {epoch}; stopped. The last good checkpoint in "
                f"{checkpoints.directory} is kept (epoch {checkpoints.latest_epoch()})"
            )
        if at["first_epoch_done"] is None:
            at["first_epoch_done"] = time.perf_counter()
        successes = log.episodes(epoch, flight.first_env_step, config.num_envs, epoch_log)
        recent_success = np.concatenate([recent_success, successes])[-200:]
        now = time.perf_counter()
        rate = config.steps_per_epoch / (now - max(flight.sent, finished_at))
        if evaluation is not None:
            train_success = float(np.mean(recent_success)) if len(recent_success) >= MIN_TRAIN_EPISODES else None
            evaluations.due(evaluation, loss, float(epoch_log.epsilon), rate, last_epoch, train_success)
        evaluations.run_ready()  # those sent, and those that waited for their program once it is compiled
        if checkpoint_due:
            # Every evaluation due up to this epoch is recorded, its policy folders written,
            # before the checkpoint that a resume would start after: a kill between the two
            # cannot lose one.
            evaluations.run_ready(block=True)
            evaluations.wait_for_exports()
            log.flush()
        if evaluations.reached_target and epoch < last_epoch:
            last_epoch = epoch + (following is not None)  # here, or after the epoch in flight
        if checkpoint_due or epoch == last_epoch:
            checkpoints.save(epoch, state)
        bar.update(task, completed=epoch, rate=rate)
        flight, finished_at = following, time.perf_counter()
    return last_epoch
