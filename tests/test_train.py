"""The trainer: epoch counters, the target network, epsilon, evaluation, a learning test on a
small budget, resume, the NaN guard and the command line.

Compiled once per session: the tiny preset's trainer and run come from conftest.py, and new
trainers of the same config (run_training, the CLI) reuse them through the compilation cache.
"""

import concurrent.futures
import csv
import dataclasses
import hashlib
import json
import math
import os
import pathlib
import shutil
import sys
import textwrap
import threading
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_peg import cli
from mjx_peg.config import EnvConfig, RenderConfig
from train.checkpoint import RunCheckpoints, config_to_dict, load_policy
from train.config import NetworkConfig, TrainConfig
from train.evaluation import random_policy_success
from train.loop import Trainer
from train.run import TrainingError, _still_compiling, run_training


def tree_equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


# ------------------------------------------------------------------------------------
# (a) The epoch: counters, learning start, params and the target network
# ------------------------------------------------------------------------------------
def test_epoch_counters(tiny_config, tiny_history):
    cfg = tiny_config
    states, logs = tiny_history["states"], tiny_history["logs"]
    assert cfg.updates_per_epoch == 2 and cfg.steps_per_epoch == 16
    for e in range(4):
        assert int(states[e].epoch) == e
        assert int(states[e].env_steps) == e * cfg.num_envs * cfg.rollout_steps
    # Epoch 1 collects 16 >= learning_starts env steps but only 4 time slots of each env: no
    # whole window of frame_stack + 1 frames yet, so no gradient step. Then updates_per_epoch.
    assert [bool(log.learning) for log in logs] == [False, True, True]
    assert [int(s.grad_steps) for s in states] == [0, 0, 2, 4]
    assert math.isnan(float(logs[0].loss)) and math.isnan(float(logs[0].q_mean))
    assert all(math.isfinite(float(log.loss)) and float(log.loss) >= 0 for log in logs[1:])
    assert logs[0].finished.shape == (cfg.rollout_steps, cfg.num_envs)


def test_total_gradient_steps_counts_the_runs_steps(tiny_config, tiny_history):
    three_epochs = dataclasses.replace(tiny_config, total_env_steps=3 * tiny_config.steps_per_epoch)
    assert three_epochs.total_gradient_steps == int(tiny_history["states"][3].grad_steps) == 4


def test_learning_rate_falls_linearly_to_its_end(tiny_config):
    from train.ddqn import learning_rate

    assert learning_rate(tiny_config) == tiny_config.learning_rate  # constant by default
    config = dataclasses.replace(tiny_config, learning_rate=1e-3, learning_rate_end=1e-4)
    schedule, total = learning_rate(config), config.total_gradient_steps
    assert float(schedule(0)) == pytest.approx(1e-3)
    assert float(schedule(total // 2)) == pytest.approx(1e-3 - 0.9e-3 * (total // 2) / total)
    assert float(schedule(total)) == pytest.approx(1e-4) and float(schedule(total + 10)) == pytest.approx(1e-4)
    with pytest.raises(ValueError, match="learning_rate_end"):
        dataclasses.replace(tiny_config, learning_rate_end=1.0)


def test_params_change_only_when_learning(tiny_history):
    states = tiny_history["states"]
    assert tree_equal(states[1].params, states[0].params)
    assert not tree_equal(states[2].params, states[1].params)
    assert not tree_equal(states[3].params, states[2].params)
    for old, new in zip(jax.tree.leaves(states[2].params), jax.tree.leaves(states[3].params), strict=True):
        assert np.all(np.isfinite(new)) and old.shape == new.shape


def test_target_is_not_copied_before_target_period(tiny_config, tiny_history):
    states = tiny_history["states"]
    assert tiny_config.target_period > int(states[3].grad_steps)
    assert tree_equal(states[0].target_params, states[0].params)  # starts as a copy
    assert tree_equal(states[3].target_params, states[0].params)  # and stays, 4 < 500 steps


@pytest.mark.parametrize("target_update", ["hard", "polyak"])
def test_target_update_counts_gradient_steps(tiny_config, tiny_history, target_update):
    """`DDQN.update` with target_period=2: copied on every second gradient step; Polyak otherwise."""
    cfg = dataclasses.replace(tiny_config, target_period=2, target_update=target_update, polyak_tau=0.25)
    trainer = Trainer(cfg)
    update = jax.jit(trainer.algorithm.update)
    sample = jax.jit(trainer.replay.sample, static_argnums=2)
    start = tiny_history["states"][2]  # a replay with transitions, params != target
    learner = start.learner
    assert int(start.grad_steps) == 2
    for step in (3, 4, 5, 6):
        params, target = learner.params, learner.target_params
        batch = sample(start.replay, jax.random.PRNGKey(step), cfg.batch_size)
        learner, (loss, _) = update(learner, batch, jax.random.PRNGKey(100 + step))
        new_params, new_target, grad_steps = jax.device_get((learner.params, learner.target_params, learner.grad_steps))
        assert int(grad_steps) == step and np.isfinite(loss)
        assert not tree_equal(new_params, params)
        if target_update == "hard":
            assert tree_equal(new_target, new_params if step % 2 == 0 else target)
        else:
            expected = jax.tree.map(lambda p, t: 0.25 * p + 0.75 * t, new_params, target)
            for x, y in zip(jax.tree.leaves(new_target), jax.tree.leaves(expected), strict=True):
                np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7)


def test_the_policy_average_follows_the_online_weights_and_is_what_a_run_exports(
    tiny_config, tiny_trainer, tiny_history, tmp_path
):
    """With policy_average_tau, each gradient step moves the average a step tau towards the new
    online weights; evaluations grade and export the average. Without it, the online weights."""
    from train.logs import RunLog
    from train.run_evaluations import RunEvaluations

    start = tiny_history["states"][2]
    assert start.learner.average_params is None and start.learner.policy_params is start.learner.params
    cfg = dataclasses.replace(tiny_config, policy_average_tau=0.25)
    trainer = Trainer(cfg)
    fresh = trainer.algorithm.init(jax.random.PRNGKey(0))
    assert tree_equal(fresh.average_params, fresh.params)
    update = jax.jit(trainer.algorithm.update)
    sample = jax.jit(trainer.replay.sample, static_argnums=2)
    learner = start.learner.replace(average_params=start.learner.target_params)  # unlike params
    for step in (3, 4):
        average = learner.average_params
        batch = sample(start.replay, jax.random.PRNGKey(step), cfg.batch_size)
        learner, _ = update(learner, batch, jax.random.PRNGKey(100 + step))
        expected = jax.tree.map(lambda p, a: 0.25 * p + 0.75 * a, learner.params, average)
        for x, y in zip(jax.tree.leaves(learner.policy_params), jax.tree.leaves(expected), strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7)
    assert not tree_equal(learner.policy_params, learner.params)
    log = RunLog(tmp_path)
    try:
        evaluations = RunEvaluations(tiny_trainer, tmp_path, log, 0.0, lambda *a: None)
        evaluations.due(dataclasses.replace(start, learner=learner), loss=0.5, epsilon=0.1, rate=1.0, last_epoch=2)
        evaluations.wait_for_exports()
    finally:
        log.close()
    assert tree_equal(load_policy(tmp_path / "policy").params, jax.device_get(learner.average_params))
    with pytest.raises(ValueError, match="policy_average_tau"):
        dataclasses.replace(tiny_config, policy_average_tau=0.0)


def test_the_two_program_epoch_is_the_one_program_epoch(tiny_trainer, tiny_history):
    # Epoch 2 is the first that learns; the reference runs both halves in one program.
    state = jax.device_put(tiny_history["states"][1])
    reference_state, reference_log = jax.jit(tiny_trainer._epoch_fn)(state)
    expected_state, expected_log = jax.device_get((reference_state, reference_log))
    assert bool(expected_log.learning)
    actual, expected = (
        jax.tree.leaves((tiny_history["states"][2], tiny_history["logs"][1])),
        jax.tree.leaves((expected_state, expected_log)),
    )
    assert len(actual) == len(expected)
    for a, e in zip(actual, expected, strict=True):
        np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(e, np.float64), rtol=1e-5, atol=1e-6)


def test_the_host_knows_which_epochs_learn_as_the_devices_do(tiny_trainer, tiny_history):
    """`TrainConfig.learns_after` (the host's choice of the learn half) against `_learns` (the
    devices' counters): on the tiny run's states, and over env steps past the replay's ring
    filling up (64 slots an env), each with the slots that so many env steps fill."""
    config, replay = tiny_trainer.config, tiny_history["states"][0].replay
    after = [(int(s.env_steps), bool(tiny_trainer._learns(s))) for s in tiny_history["states"][1:]]
    assert [learns for _, learns in after] == [False, True, True]
    assert all(config.learns_after(env_steps) == learns for env_steps, learns in after)
    for rollout_steps in range(0, 80):
        env_steps, slots = rollout_steps * config.num_envs, min(rollout_steps, tiny_trainer.replay.steps_per_env)
        state = SimpleNamespace(env_steps=jnp.int32(env_steps), replay=replay.replace(count=jnp.int32(slots)))
        assert config.learns_after(env_steps) == bool(tiny_trainer._learns(state)), rollout_steps
    assert not config.learns_after(8) and config.learns_after(80 * config.num_envs)


def test_epochs_before_learning_starts_run_while_learn_compiles(tiny_config, tiny_history):
    """`compile` leaves the learn program compiling; an epoch that ends before `learning_starts`
    runs the small idle program in its place, the first that may learn waits for it, and the
    states and logs are those of the trainer that jits the epoch directly (`tiny_history`).
    With `learning_starts` 32 the tiny preset trains as it does at 16: its first epoch has too
    few transitions to learn either way."""
    config = dataclasses.replace(tiny_config, learning_starts=32)
    assert config.total_gradient_steps == tiny_config.total_gradient_steps
    trainer = Trainer(config)
    seconds = trainer.compile(evaluation_first=True)  # as on a GPU (on a CPU it goes last)
    assert {"init", "collect", "idle"} <= set(seconds)
    assert list(trainer.compile_timeline) == [f"evaluate-{config.eval_envs}", "collect", "init", "learn", "idle"]
    learn = trainer._learn_pending.result()
    trainer._learn_pending = still_compiling = concurrent.futures.Future()
    assert trainer.learn_compiling()
    lock = threading.Lock()

    def finish_compiling():  # by the test before epoch 2, or after a minute if epoch 1 waits for it
        with lock:
            if not still_compiling.done():
                still_compiling.set_result(learn)

    safety = threading.Timer(60, finish_compiling)
    safety.start()
    state, log = trainer.epoch(trainer.init())  # 16 env steps, before learning starts
    assert trainer.learn_compiling() and not bool(log.learning)
    expected = (tiny_history["states"][1], tiny_history["logs"][0])  # NaN metrics: no gradient step
    assert all(
        np.array_equal(a, b, equal_nan=True)
        for a, b in zip(jax.tree.leaves(jax.device_get((state, log))), jax.tree.leaves(expected), strict=True)
    )
    threading.Timer(0.3, finish_compiling).start()
    state, log = trainer.epoch(state)  # 32 env steps: waits for learn, and learns
    safety.cancel()
    assert not trainer.learn_compiling() and bool(log.learning)
    assert tree_equal(jax.device_get((state, log)), (tiny_history["states"][2], tiny_history["logs"][1]))


@pytest.mark.parametrize(
    "done, line",
    [
        ({"init", "collect", "learn", "evaluate-4"}, None),
        ({"init", "collect", "learn"}, "the evaluation's program compiles while training starts"),
        ({"init", "collect", "evaluate-4"}, "the learn program compiles while training starts"),
        ({"init", "collect"}, "the learn and evaluation programs compile while training starts"),
    ],
)
def test_the_run_says_which_programs_compile_while_training_starts(done, line):
    assert _still_compiling(dict.fromkeys(done, 1.0), eval_envs=4) == line


def test_epsilon_schedule(tiny_config, tiny_trainer, tiny_history):
    cfg = tiny_config  # 1.0 -> 0.05 over 32 env steps
    assert float(tiny_trainer.epsilon(0)) == pytest.approx(1.0)
    assert float(tiny_trainer.epsilon(8)) == pytest.approx(1.0 - 0.95 / 4)
    assert float(tiny_trainer.epsilon(cfg.epsilon_decay_steps)) == pytest.approx(0.05)
    assert float(tiny_trainer.epsilon(10 * cfg.epsilon_decay_steps)) == pytest.approx(0.05)
    # Each epoch reports epsilon at its last env step count: 16, 32, 48.
    logs = tiny_history["logs"]
    np.testing.assert_allclose([float(log.epsilon) for log in logs], [0.525, 0.05, 0.05], rtol=1e-6)


def test_rollout_fills_the_replay_with_the_env_frames(tiny_config, tiny_trainer, tiny_history):
    """What the rollout stores agrees with the env's own frame stacks, resets and rewards."""
    states, logs = tiny_history["states"], tiny_history["logs"]
    k = tiny_config.env.render.frame_stack
    steps = 3 * tiny_config.rollout_steps  # per env, all stored (64 slots)
    final, items = states[3], states[3].replay.items
    assert int(final.replay.count) == steps and int(final.replay.write_index) == steps
    assert items.frame.dtype == np.uint8
    finished = np.concatenate([log.finished for log in logs])  # (steps, envs): the state after step t is done
    # Slot t holds the state at time t: a reset step exactly when the state before it was done.
    # `init`'s episodes are finished ones, so the first step resets every env to its key's start.
    np.testing.assert_array_equal(items.is_reset[1:steps], finished[:-1])
    assert items.is_reset[0].all() and items.is_reset[steps:].all()
    np.testing.assert_array_equal(items.step_count[:2], 0)
    np.testing.assert_array_equal(
        items.step_count[1:steps], np.where(items.is_reset[: steps - 1], 0, items.step_count[: steps - 1] + 1)
    )
    first = jax.jit(jax.vmap(tiny_trainer.env.reset))(states[0].env_state.rng)
    np.testing.assert_array_equal(items.frame[1], first.obs[..., -1])
    np.testing.assert_array_equal(items.terminated[:steps], np.concatenate([log.success for log in logs]))
    # Envs whose episode ran through all the steps: the current stack holds the last k - 1 stored
    # frames (and one not stored yet), and the stored ("progress") rewards telescope to the
    # potential's change over the episode: d and the angle error at the start and now.
    whole = ~finished.any(axis=0)
    assert whole.any()
    stored = np.moveaxis(items.frame[steps - k + 1 : steps], 0, -1)  # (envs, H, W, k - 1)
    np.testing.assert_array_equal(stored[whole], final.env_state.obs[whole][..., :-1])
    assert tiny_config.reward_transform == "progress"
    start, now = first, final.env_state

    def potential(state):
        return -(state.distance_mm + tiny_config.angle_weight * state.angle_error_deg)

    telescoped = tiny_config.reward_scale * (potential(now) - potential(start))
    np.testing.assert_allclose(items.reward[1:steps, whole].sum(axis=0), telescoped[whole], rtol=1e-4, atol=1e-3)


# ------------------------------------------------------------------------------------
# (a) Evaluation and the random baseline
# ------------------------------------------------------------------------------------
def test_evaluation_returns_one_result_per_episode(tiny_config, tiny_trainer, tiny_history):
    params = tiny_history["states"][3].params
    result = jax.device_get(tiny_trainer.evaluate(params, seed=5))
    env = tiny_config.env
    n = tiny_config.eval_envs
    for field in dataclasses.fields(result):
        assert getattr(result, field.name).shape == (n,), field.name
    assert set(np.unique(result.success).tolist()) <= {False, True}
    assert np.all((result.length >= 1) & (result.length <= env.max_steps))
    assert set(result.position.tolist()) <= set(env.start_positions)
    assert np.all(np.isfinite(result.episode_return)) and np.all(result.final_distance_mm >= 0)
    assert np.all((result.final_angle_deg >= 0) & (result.final_angle_deg <= 90))
    # An episode succeeds at the goal or runs to the step limit.
    at_goal = (result.final_distance_mm <= env.success_distance_mm) & (result.final_angle_deg <= env.success_angle_deg)
    np.testing.assert_array_equal(result.success, at_goal)
    assert np.all(result.length[~result.success] == env.max_steps)
    again = jax.device_get(tiny_trainer.evaluate(params, seed=5))
    assert tree_equal(again, result)


def test_a_policy_stuck_on_one_action_fails_in_loops(tiny_config, tiny_trainer, tiny_history):
    from train.logs import eval_summary

    # All-zero parameters give equal values, so the greedy action is always 0 (-x, -y, -roll):
    # the setpoint runs into the workspace's corner and stays there, a loop of one setpoint.
    stuck = jax.tree.map(jnp.zeros_like, tiny_history["states"][0].params)
    result = jax.device_get(tiny_trainer.evaluate(stuck, seed=5))
    assert not result.looped[result.success].any()  # a success is no loop
    np.testing.assert_array_equal(result.looped, ~result.success)
    summary = eval_summary(result, tiny_config.env.start_positions)
    assert summary["failures_looping"] == (1.0 if (~result.success).any() else 0.0)
    # Random actions wander: some failures revisit a setpoint within the window, not all.
    wandering = jax.device_get(tiny_trainer.evaluate(stuck, seed=5, epsilon=1.0))
    assert not wandering.looped[wandering.success].any()


def test_random_policy_success_is_a_rate(tiny_config, tiny_trainer):
    rate = random_policy_success(tiny_trainer, seed=3, num_episodes=tiny_config.eval_envs)
    assert 0.0 <= rate <= 1.0
    assert rate * tiny_config.eval_envs == pytest.approx(round(rate * tiny_config.eval_envs))


def test_epsilon_one_is_the_random_policy_on_the_same_program(tiny_config, tiny_trainer, tiny_history):
    trained, initial = tiny_history["states"][3].params, tiny_history["states"][0].params
    greedy = jax.device_get(tiny_trainer.evaluate(trained, seed=5))
    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, seconds, **_: compiles.append(event) if event.endswith("backend_compile_duration") else None
    )
    assert tree_equal(jax.device_get(tiny_trainer.evaluate(trained, seed=5, epsilon=0.0)), greedy)
    random_a = jax.device_get(tiny_trainer.evaluate(trained, seed=5, epsilon=1.0))
    random_b = jax.device_get(tiny_trainer.evaluate(initial, seed=5, epsilon=1.0))
    assert tree_equal(random_a, random_b)  # the network's values choose no action
    np.testing.assert_array_equal(random_a.position, greedy.position)  # the same start states
    assert not np.array_equal(random_a.final_distance_mm, greedy.final_distance_mm)
    rate = random_policy_success(tiny_trainer, seed=5, num_episodes=tiny_config.eval_envs, params=initial)
    assert rate == pytest.approx(float(np.mean(random_a.success)))
    assert compiles == []  # every call above ran the one compiled evaluation of eval_envs episodes
    jax.jit(lambda x: 3.0 * x + 1.0)(np.arange(3.0))
    assert compiles  # and the listener does see a compilation


# ------------------------------------------------------------------------------------
# (b) Learning on a small budget
# ------------------------------------------------------------------------------------
LEARNING_CONFIG = TrainConfig(
    # The paper's scene and actions, made learnable in a few thousand CPU env steps: reaching the
    # grasp point (d <= 10 mm) is success whatever the angle, within 25 steps, from 32x32 frames.
    env=EnvConfig(render=RenderConfig(image_size=32, supersample=1), success_angle_deg=90.0, max_steps=25),
    network=NetworkConfig(
        conv_features=(16, 16), conv_kernels=(4, 3), conv_strides=(2, 2), hidden=64, conv_impl="im2col"
    ),
    num_envs=16,
    rollout_steps=16,
    total_env_steps=6144,
    replay_ratio=0.25,
    batch_size=32,
    buffer_size=16384,
    learning_starts=1024,
    learning_rate=5e-4,
    target_period=200,
    epsilon_decay_steps=6000,
    angle_weight=0.0,  # the angle plays no part in this task's success
    eval_every=8,
    eval_envs=128,
    checkpoint_every=24,
)
LEARNING_JOB = textwrap.dedent(
    """
    import json, pathlib, sys
    from train.checkpoint import train_config_from_dict
    from train.run import run_training

    config = train_config_from_dict(json.loads(sys.argv[1]))
    run_dir = pathlib.Path(sys.argv[2]) / "run"
    result = run_training(config, run_dir, progress=False, random_baseline=True)
    curve = [json.loads(line) for line in (run_dir / "eval.jsonl").read_text().splitlines()]
    best = json.loads((run_dir / "best_policy" / "policy.json").read_text())["metadata"]
    print("RESULT " + json.dumps({
        "best": (best["env_steps"], best["success_rate"]),
        "greedy": result.final_eval["success_rate"], "random": result.random_success,
        "env_steps": result.env_steps, "seconds": result.wall_seconds,
        "curve": [(r["env_steps"], r["success_rate"], r["final_distance_mm"]) for r in curve],
    }))
    """
)
# The same budget with the cpu preset's pieces: 3-step returns, the auxiliary loss, the dueling
# head, DrQ's shift (2 pixels of 32, the presets' 4 of 64), a success bonus of 100 and the
# Polyak-averaged target (the gpu preset has all but the last).
PIECES_CONFIG = dataclasses.replace(
    LEARNING_CONFIG,
    n_step=3,
    aux_weight=1.0,
    augment_pad=2,
    success_bonus=100.0,
    target_update="polyak",
    polyak_tau=0.005,
    network=dataclasses.replace(LEARNING_CONFIG.network, dueling=True),
)
# Started with the session (conftest.background_jobs), so they compile beside the other tests.
BACKGROUND_JOBS = {
    name: (
        [sys.executable, "-c", LEARNING_JOB, json.dumps(config_to_dict(config))],
        {**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    for name, config in (("learning", LEARNING_CONFIG), ("pieces", PIECES_CONFIG))
}


@pytest.fixture(scope="module")
def learning_job(background_jobs):
    return background_jobs


@pytest.fixture(scope="module")
def pieces_job(background_jobs):
    return background_jobs


def test_learns_to_beat_the_random_policy(learning_job):
    result = learning_job.result("learning", timeout=1200)
    greedy, random = result["greedy"], result["random"]
    print(
        f"\nlearning test: greedy success {greedy:.1%} vs random policy {random:.1%} "
        f"({LEARNING_CONFIG.eval_envs} episodes each) after {result['env_steps']} env steps, "
        f"{result['seconds']:.0f} s; curve (env steps, greedy success, final d mm): {result['curve']}"
    )
    assert result["env_steps"] == LEARNING_CONFIG.total_env_steps
    assert greedy >= random + 0.3, result
    # best_policy/ holds the first evaluation with the run's highest greedy success
    best_success = max(success for _, success, _ in result["curve"])
    first_best = next(steps for steps, success, _ in result["curve"] if success == best_success)
    assert result["best"] == [first_best, best_success]


def test_the_presets_pieces_learn_the_task_to_the_end(learning_job, pieces_job):
    plain = learning_job.result("learning", timeout=1200)
    pieces = pieces_job.result("pieces", timeout=1200)

    def area(curve):  # mean greedy success over the run's evaluations: how early it learns
        return float(np.mean([success for _, success, _ in curve]))

    # Two seeds each, on 2 cores of a 16-core host (docs/benchmarks.md, "Learning test"): the
    # pieces ended at 93.8% and 89.1% (mean over evaluations 64.1% and 79.2%), the plain learner
    # at 98.4% and 62.5% (80.5% and 80.2%): the pieces learn a little later on this task, whose
    # angle does not matter, and do not fall back at the end.
    print(
        f"\nlearning test with the presets' pieces: greedy success {pieces['greedy']:.1%} "
        f"(plain {plain['greedy']:.1%}); mean over evaluations {area(pieces['curve']):.1%} "
        f"(plain {area(plain['curve']):.1%}); curve {pieces['curve']}"
    )
    assert pieces["greedy"] >= 0.8, pieces
    assert pieces["greedy"] >= pieces["random"] + 0.5, pieces


# ------------------------------------------------------------------------------------
# (c) An interrupted and resumed run reproduces the uninterrupted one
# ------------------------------------------------------------------------------------
def read_episodes(run_dir):
    with (run_dir / "episodes.csv").open(newline="") as f:
        return list(csv.reader(f))


def read_evals(run_dir):
    records = [json.loads(line) for line in (run_dir / "eval.jsonl").read_text().splitlines() if line.strip()]
    for record in records:
        due, ran = record.pop("due_seconds"), record.pop("wall_seconds")
        assert 0 < due <= ran
    return records


def test_resumed_run_reproduces_the_uninterrupted_run(tiny_config, tiny_trainer, tiny_run, tmp_path, capsys):
    run_a, result_a = tiny_run
    assert result_a.epochs == tiny_config.num_epochs == 4
    # The run compiled its five programs ahead of time (Trainer.compile), and timed each.
    evaluate = f"evaluate-{tiny_config.eval_envs}"
    assert set(result_a.compile_seconds) == {"lower", "init", "collect", "learn", "idle", evaluate}
    assert all(seconds > 0 for seconds in result_a.compile_seconds.values())
    run_b = tmp_path / "b"
    first = run_training(tiny_config, run_b, progress=False, stop_after_epochs=2)
    assert first.epochs == 2 and RunCheckpoints(run_b, 2).latest_epoch() == 2
    printed = capsys.readouterr().out
    # `tiny_run` stored its traced programs beside the compile cache: this run loaded them.
    assert "5 traced programs loaded in" in printed and "tracing" not in printed
    # The replay's size line: transitions of frame bytes plus the per-step fields.
    assert tiny_trainer.replay.bytes_per_transition() == 64 * 64 + 14
    mib = tiny_config.buffer_size * (64 * 64 + 14) / 2**20
    assert f"replay: {tiny_config.buffer_size} transitions, {mib:.1f} MiB (" in printed
    # The config passed on resume is ignored: the run's own config.json is used.
    second = run_training(dataclasses.replace(tiny_config, seed=99), run_b, resume=True, progress=False)
    assert second.epochs == 4 and second.env_steps == result_a.env_steps

    assert read_episodes(run_b) == read_episodes(run_a)
    evals_a = read_evals(run_a)
    assert [e["epoch"] for e in evals_a] == [2, 4]
    assert read_evals(run_b) == evals_a
    policy_a, policy_b = load_policy(run_a / "policy"), load_policy(run_b / "policy")
    assert tree_equal(policy_a.params, policy_b.params)
    assert policy_a.metadata["epoch"] == policy_b.metadata["epoch"] == 4
    assert second.final_eval == result_a.final_eval


def test_the_run_sends_the_next_epoch_before_reading_a_log_and_trains_as_a_plain_loop(
    tiny_config, tiny_trainer, tiny_history, tiny_run, tmp_path, monkeypatch
):
    """Between evaluations and checkpoints the loop keeps an epoch in flight while it reads the
    one before; the run's state and episodes are those of `trainer.epoch` in a plain loop."""
    events = []

    class RecordingTrainer(Trainer):
        def epoch(self, ts, env_steps=None):
            events.append(("send", int(ts.epoch) + 1))
            return super().epoch(ts, env_steps)

        def to_host(self, tree):
            if hasattr(tree, "finished"):  # an epoch's log
                events.append(("read", None))
            return Trainer.to_host(tree)

    monkeypatch.setattr("train.run.Trainer", RecordingTrainer)
    sparse = dataclasses.replace(tiny_config, eval_every=4, checkpoint_every=4)
    run_dir = tmp_path / "ahead"
    result = run_training(sparse, run_dir, progress=False, stop_after_epochs=3)
    assert result.epochs == 3
    sends = [epoch for kind, epoch in events if kind == "send"]
    assert sends == [1, 2, 3]
    # Epochs 1 and 2 are read with the next one sent; epoch 3, the last, is read alone.
    kinds = [kind for kind, _ in events]
    assert kinds == ["send", "send", "read", "send", "read", "read"], events
    checkpoints = RunCheckpoints(run_dir, sparse.keep_checkpoints)
    restored = jax.device_get(checkpoints.restore(3, tiny_trainer.abstract_state(tiny_history["states"][0])))
    checkpoints.close()
    assert tree_equal(restored, tiny_history["states"][3])
    assert read_episodes(run_dir) == [row for row in read_episodes(tiny_run[0]) if row[1] in ("epoch", "1", "2", "3")]


class CompiledFirst(Trainer):
    """A Trainer whose `compile` returns once every program is compiled: no epoch or evaluation
    of the run waits for one."""

    def compile(self, *args, **kwargs):
        seconds = super().compile(*args, **kwargs)
        for future in (self._learn_pending, *self.evaluator.pending.values()):
            future.result()
        return seconds


def test_an_evaluation_goes_to_the_devices_before_the_next_epoch_and_is_read_while_it_runs(
    tiny_config, tiny_run, tmp_path, monkeypatch
):
    """An evaluation between checkpoints keeps the epoch pipeline full: it is sent on a copy of
    its epoch's params before the next epoch (which donates them), and its result is read after
    that epoch is sent; its records are those of the run that evaluated at its checkpoints, with
    nothing in flight."""
    events = []

    class RecordingTrainer(CompiledFirst):
        def epoch(self, ts, env_steps=None):
            events.append("send")
            return super().epoch(ts, env_steps)

        def evaluate(self, params, seed, num_episodes=None, epsilon=0.0):
            events.append("evaluate")
            return super().evaluate(params, seed, num_episodes, epsilon)

        def to_host(self, tree):
            if hasattr(tree, "finished"):  # an epoch's log
                events.append("read")
            elif hasattr(tree, "final_distance_mm"):  # an evaluation's result
                events.append("read evaluation")
            return Trainer.to_host(tree)

    monkeypatch.setattr("train.run.Trainer", RecordingTrainer)
    assert tiny_config.eval_every == 2 and tiny_config.num_epochs == 4
    run_dir = tmp_path / "evaluating"
    run_training(dataclasses.replace(tiny_config, checkpoint_every=100), run_dir, progress=False)
    epochs = events[events.index("send") :]
    epoch_1 = ["send", "send", "read"]
    epoch_2 = ["evaluate", "send", "read", "read evaluation"]  # the evaluation of epoch 2 runs before epoch 3
    epoch_3 = ["send", "read"]
    epoch_4 = ["evaluate", "read", "read evaluation"]  # the last: nothing follows
    assert epochs[:12] == epoch_1 + epoch_2 + epoch_3 + epoch_4, events

    def records(folder):
        lines = (folder / "eval.jsonl").read_text().splitlines()
        timings = ("wall_seconds", "due_seconds")
        return [{k: v for k, v in json.loads(line).items() if k not in timings} for line in lines]

    assert [r["epoch"] for r in records(run_dir)] == [2, 4]
    assert records(run_dir) == records(tiny_run[0])  # evaluated with its checkpoints, the pipeline drained


def test_an_evaluation_that_reaches_the_target_stops_the_run_after_the_epoch_in_flight(
    tiny_config, tmp_path, monkeypatch
):
    """A target of 0 is reached by the first evaluation (epoch 2, no checkpoint due): epoch 3
    was sent before its result was read, so the run ends there, saved, without evaluating it."""
    monkeypatch.setattr("train.run.Trainer", CompiledFirst)
    config = dataclasses.replace(tiny_config, stop_at_success=0.0, checkpoint_every=100)
    result = run_training(config, tmp_path / "run", progress=False)
    evals = [json.loads(line) for line in (tmp_path / "run" / "eval.jsonl").read_text().splitlines()]
    assert [e["epoch"] for e in evals] == [2] and result.epochs == 3
    assert result.env_steps == 3 * config.steps_per_epoch
    checkpoints = RunCheckpoints(tmp_path / "run", config.keep_checkpoints)
    assert checkpoints.latest_epoch() == 3
    checkpoints.close()
    assert load_policy(tmp_path / "run" / "policy").metadata["epoch"] == 2


def test_resume_needs_a_run(tiny_config, tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        run_training(tiny_config, tmp_path / "empty", resume=True, progress=False)


# ------------------------------------------------------------------------------------
# (d) The NaN guard
# ------------------------------------------------------------------------------------
def test_nan_loss_stops_the_run_and_keeps_the_last_checkpoint(
    tiny_config, tiny_trainer, tiny_history, tiny_run, tmp_path, monkeypatch
):
    """Params turned to NaN after epoch 2 make the real compiled epoch's loss NaN in epoch 3."""

    class PoisonedTrainer(Trainer):
        def epoch(self, ts, env_steps=None):
            if int(ts.epoch) == 2:
                ts = ts.replace(params=jax.tree.map(lambda p: p * jnp.nan, ts.params))
            return super().epoch(ts, env_steps)

    monkeypatch.setattr("train.run.Trainer", PoisonedTrainer)
    run_dir = tmp_path / "nan"
    with pytest.raises(TrainingError, match=r"loss is nan at epoch 3.*epoch 2"):
        run_training(tiny_config, run_dir, progress=False)

    checkpoints = RunCheckpoints(run_dir, tiny_config.keep_checkpoints)
    assert checkpoints.latest_epoch() == 2
    like = tiny_history["states"][0]
    restored = jax.device_get(checkpoints.restore(2, tiny_trainer.abstract_state(like)))
    checkpoints.close()
    # The epoch-2 state of the poisoned run is that of the tiny run and of the tiny trainer.
    assert int(restored.epoch) == 2 and int(restored.env_steps) == 32
    assert tree_equal(restored, tiny_history["states"][2])
    policy = load_policy(run_dir)  # exported at the epoch-2 evaluation
    assert policy.metadata["epoch"] == 2
    assert tree_equal(policy.params, restored.params)
    assert read_episodes(run_dir) == [row for row in read_episodes(tiny_run[0]) if row[1] in ("epoch", "1", "2")]


# ------------------------------------------------------------------------------------
# (e) The command line
# ------------------------------------------------------------------------------------
def exit_status(argv) -> int:
    """`mjx-peg ARGV`'s exit status: main's return value, or the code tyro exits with."""
    try:
        return cli.main(argv)
    except SystemExit as exit_:
        return exit_.code


def tree_digest(folder: pathlib.Path) -> dict:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.rglob("*") if p.is_file()
    }


def test_cli_unknown_preset(capsys):
    assert exit_status(["train", "--preset", "nope"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "tiny" in err


def test_cli_invalid_field_value(tmp_path, capsys):
    run_dir = tmp_path / "never"
    assert exit_status(["train", "--preset", "tiny", "--config.gamma", "1.5", "--run-dir", str(run_dir)]) == 2
    captured = capsys.readouterr()
    assert "gamma" in captured.err + captured.out
    assert not run_dir.exists()


def test_the_run_grades_its_best_policy_again_on_the_baselines_episodes(tiny_config, tiny_trainer, tiny_run):
    from train.checkpoint import load_policy
    from train.logs import eval_summary
    from train.run import BASELINE_SEED

    run_dir, result = tiny_run
    best = load_policy(run_dir / "best_policy")
    assert result.best_epoch == best.metadata["epoch"]
    regraded = result.best_regraded
    assert regraded["episodes"] == tiny_config.eval_envs
    # The same policy on the random baseline's start states, evaluated here from its folder.
    again = tiny_trainer.evaluate(best.params, seed=tiny_config.seed + BASELINE_SEED)
    expected = eval_summary(tiny_trainer.to_host(again), tiny_config.env.start_positions)
    assert regraded["success_rate"] == expected["success_rate"]
    assert regraded["final_distance_mm"] == pytest.approx(expected["final_distance_mm"])


def test_cli_refuses_an_existing_run_without_resume(tiny_run, tmp_path, capsys):
    run_dir = tmp_path / "existing"
    shutil.copytree(tiny_run[0], run_dir)
    before = tree_digest(run_dir)
    assert exit_status(["train", "--preset", "tiny", "--run-dir", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert str(run_dir) in err and "--resume" in err and len(err.strip().splitlines()) == 1
    assert tree_digest(run_dir) == before


def test_cli_eval_of_a_missing_checkpoint(tmp_path, capsys):
    missing = tmp_path / "nonexistent"
    assert exit_status(["eval", str(missing)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(missing) in err


@pytest.mark.parametrize("damage", ["garbage_sidecar", "no_params", "garbage_params", "empty_folder"])
def test_cli_eval_of_a_corrupt_checkpoint(tiny_run, tmp_path, capsys, damage):
    policy = tmp_path / "policy"
    shutil.copytree(tiny_run[0] / "policy", policy)
    if damage == "garbage_sidecar":
        (policy / "policy.json").write_text("{not json")
    elif damage == "no_params":
        shutil.rmtree(policy / "params")
    elif damage == "garbage_params":
        for path in (policy / "params").rglob("*"):
            if path.is_file():
                path.write_bytes(b"\x00garbage" * 3)
    else:
        shutil.rmtree(policy)
        policy.mkdir()
    assert exit_status(["eval", str(policy)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(policy) in err and err.startswith("mjx-peg eval: checkpoint ")


def test_cli_eval_prints_a_table(tiny_config, tiny_run, capsys):
    run_dir, _ = tiny_run
    assert exit_status(["eval", str(run_dir), "--episodes", str(tiny_config.eval_envs), "--seed", "3"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split()[:3] == ["position", "episodes", "success"])
    rows = [line.split() for line in lines[header + 1 :] if line.split() and line.split()[0] in ("1", "2", "3", "all")]
    assert rows[-1][0] == "all" and int(rows[-1][1]) == tiny_config.eval_envs
    assert sum(int(r[1]) for r in rows[:-1]) == tiny_config.eval_envs
    assert "random policy success rate" in out
