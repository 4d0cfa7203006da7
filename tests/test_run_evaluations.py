"""A run's evaluations: one due while its program compiles waits, with a copy of its params,
and records what an immediate evaluation of those params would."""

import concurrent.futures
import json
import time

import jax
import numpy as np
import pytest

from train.checkpoint import load_policy
from train.logs import RunLog, eval_summary
from train.run_evaluations import BEST_POLICY_DIR, RunEvaluations


def test_an_evaluation_due_while_compiling_runs_later_on_its_own_params(tiny_config, tiny_trainer, tmp_path):
    trainer, n = tiny_trainer, tiny_config.eval_envs
    state = trainer.init()
    for _ in range(2):
        state, _ = trainer.epoch(state)
    params_at_2 = jax.device_get(state.params)
    compiling = concurrent.futures.Future()
    trainer.evaluator.pending[n] = compiling  # as `compile` leaves it: still compiling
    lines = []
    log = RunLog(tmp_path)
    try:
        evaluations = RunEvaluations(trainer, tmp_path, log, time.perf_counter(), lambda *a: lines.append(a))
        assert trainer.evaluation_compiling()
        evaluations.due(state, loss=0.5, epsilon=0.25, rate=100.0, last_epoch=4)
        assert evaluations.deferred == 1 and lines == []
        state, _ = trainer.epoch(state)  # the epoch donates the state; the waiting evaluation kept a copy
        evaluations.run_ready()
        assert lines == [] and (tmp_path / "eval.jsonl").read_text() == ""
        compiling.set_result(trainer.evaluator.compiled.get(n) or trainer.evaluator.jitted(n))
        assert not trainer.evaluation_compiling()
        evaluations.run_ready()
        assert len(lines) == 1
        # At the run's last epoch an evaluation never waits.
        evaluations.due(state, loss=0.4, epsilon=0.2, rate=100.0, last_epoch=3)
        evaluations.wait_for_exports()  # the policy folders are written in a thread
    finally:
        trainer.evaluator.pending.pop(n, None)
        log.close()
    records = [json.loads(line) for line in (tmp_path / "eval.jsonl").read_text().splitlines()]
    assert [(r["epoch"], r["loss"], r["epsilon"]) for r in records] == [(2, 0.5, 0.25), (3, 0.4, 0.2)]
    assert records[0]["env_steps"] == 2 * tiny_config.steps_per_epoch
    # The first waited while an epoch ran: it fell due before the second, and ran after it did.
    assert records[0]["due_seconds"] < records[1]["due_seconds"] <= records[1]["wall_seconds"]
    assert records[0]["due_seconds"] < records[0]["wall_seconds"]
    immediate = eval_summary(
        trainer.to_host(trainer.evaluate(params_at_2, seed=tiny_config.seed + 1_000_003 * 2)),
        tiny_config.env.start_positions,
    )
    assert {k: records[0][k] for k in immediate} == json.loads(json.dumps(immediate))
    (line,) = lines[0]  # the row under train.logs.EVAL_ROW_HEADER: epoch, env steps, ..., greedy success
    assert line.split()[:2] == ["2", str(2 * tiny_config.steps_per_epoch)]
    assert f"{immediate['success_rate']:.1%}" in line.split()
    assert evaluations.deferred == 1 and evaluations.summary["success_rate"] == records[1]["success_rate"]
    # The latest policy is the second evaluation's; the best, the first's unless the second beat it.
    best = load_policy(tmp_path / BEST_POLICY_DIR)
    assert load_policy(tmp_path / "policy").metadata["epoch"] == 3
    assert best.metadata["epoch"] == (3 if records[1]["success_rate"] > records[0]["success_rate"] else 2)
    if best.metadata["epoch"] == 2:
        for a, b in zip(jax.tree.leaves(best.params), jax.tree.leaves(params_at_2), strict=True):
            np.testing.assert_array_equal(a, b)


def test_a_policy_folder_that_cannot_be_written_raises_when_the_run_waits_for_it(tiny_trainer, tmp_path):
    """The exports run in a thread; their error reaches the run at the next evaluation or when
    it waits for them, and names the folder."""
    state = tiny_trainer.init()
    (tmp_path / "occupied").write_text("a file where the run folder should be")
    run_dir = tmp_path / "occupied" / "run"
    log = RunLog(tmp_path)
    try:
        evaluations = RunEvaluations(tiny_trainer, run_dir, log, time.perf_counter(), lambda *a: None)
        evaluations.due(state, loss=0.5, epsilon=0.1, rate=1.0, last_epoch=1)
        with pytest.raises(OSError, match="occupied"):
            evaluations.wait_for_exports()
        evaluations.wait_for_exports()  # raised once; nothing is left waiting
    finally:
        log.close()
