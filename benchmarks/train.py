"""`mjx-peg bench train`: wall-clock to a greedy success rate, and env-steps/s while learning.

Runs a real training run (a preset, by default "gpu") into a fresh run folder, compilation
included in the wall-clock, and measures the env-only throughput of the same batch of envs in
the same process as the baseline for "env-steps/s while learning". It also reports when the
first epoch ended and the seconds the evaluations took up to the target, and the host it ran
on: compile times differ between hosts of one GPU, since XLA compiles on the CPU.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import tempfile
import time

import jax

from benchmarks.host import host_summary
from train.config import PRESETS, TrainConfig

DEFAULT_PRESET = "gpu"


@dataclasses.dataclass(frozen=True)
class TrainBenchCommand:
    """Benchmark training: time to a greedy success rate, env-steps/s while learning."""

    config: TrainConfig = PRESETS[DEFAULT_PRESET]
    """The run's configuration (start from --preset, override any field)."""
    target_success: float = 0.95
    """Greedy success rate to reach (evaluated every `eval_every` epochs)."""
    total_env_steps: int | None = None
    """Override the preset's budget of env steps (--config.total-env-steps)."""
    seed: int | None = None
    """Override the preset's seed (--config.seed)."""
    kernel: str | None = None
    """Override the preset's kernel for the env's frames (--config.env.render.kernel: xla,
    pallas)."""
    run_dir: str | None = None
    """Run folder (None: a fresh temporary folder)."""
    json_out: str | None = None
    """Write the results to this JSON file."""


def env_only_rate(env, num_envs: int, steps: int = 20) -> float:
    """Env-steps/s of `num_envs` envs stepping with random actions (compiled first)."""

    @jax.jit
    def run(states, key):
        def body(states, k):
            actions = jax.random.randint(k, (num_envs,), 0, env.num_actions)
            return jax.vmap(env.step)(states, actions), None

        states, _ = jax.lax.scan(body, states, jax.random.split(key, steps))
        return states

    states = env.batch_reset(jax.random.PRNGKey(0), num_envs)
    jax.block_until_ready(run(states, jax.random.PRNGKey(1)))
    tick = time.perf_counter()
    jax.block_until_ready(run(states, jax.random.PRNGKey(2)))
    return num_envs * steps / (time.perf_counter() - tick)


def main(argv: list[str]) -> int:
    from mjx_peg.usage import UsageError
    from train.checkpoint import config_to_dict
    from train.cli import flat_config, parse_preset_command
    from train.run import run_training

    summary = "Benchmark training: time to a greedy success rate, env-steps/s while learning."
    preset, command = parse_preset_command(TrainBenchCommand, argv, "mjx-peg bench train", summary, DEFAULT_PRESET)
    if command is None:
        return 0
    config = dataclasses.replace(command.config, stop_at_success=command.target_success)
    if command.total_env_steps:
        config = dataclasses.replace(config, total_env_steps=command.total_env_steps)
    if command.seed is not None:
        config = dataclasses.replace(config, seed=command.seed)
    if command.kernel is not None:
        try:
            render = dataclasses.replace(config.env.render, kernel=command.kernel)
        except ValueError as error:
            raise UsageError(f"--kernel: {error}") from None
        config = dataclasses.replace(config, env=dataclasses.replace(config.env, render=render))
    preset_fields = flat_config(config_to_dict(PRESETS[preset]))
    # What the run changes of its preset, the target aside (`stop_at_success`).
    untargeted = dataclasses.replace(config, stop_at_success=preset_fields["stop_at_success"])
    run_fields = flat_config(config_to_dict(untargeted))
    run_dir = pathlib.Path(command.run_dir or tempfile.mkdtemp(prefix="mjx-peg-bench-")) / "run"
    device = jax.devices()[0]
    host = host_summary()  # before the run, whose compilations load the CPU
    started = time.perf_counter()
    result = run_training(config, run_dir, progress=False, random_baseline=True)
    wall = time.perf_counter() - started
    evals = [json.loads(line) for line in (run_dir / "eval.jsonl").read_text().splitlines() if line.strip()]
    reached = next((e for e in evals if e["success_rate"] >= command.target_success), None)
    from mjx_peg import make_env

    env = make_env(config.env)
    env_rate = env_only_rate(env, config.num_envs)
    learning_rate = result.env_steps / result.wall_seconds
    # Steady state: epochs between the first and the last evaluation, no compile in them,
    # timed from when training reached each one (an evaluation that waited for its program
    # ran later than that).
    steady = None
    if len(evals) >= 2:
        first, last = evals[0], evals[-1]
        steady = (last["env_steps"] - first["env_steps"]) / max(last["due_seconds"] - first["due_seconds"], 1e-9)
    # An evaluation that ran when it fell due took its `wall_seconds - due_seconds` (the program
    # on the device, its results to the host); one that waited for its program, longer.
    until_target = evals[: evals.index(reached) + 1] if reached else evals
    evaluation_seconds = sum(e["wall_seconds"] - e["due_seconds"] for e in until_target)
    report = {
        "device": f"{device.platform}:{device.device_kind}",
        "host": host,
        "preset": preset,
        "config_overrides": {name: value for name, value in run_fields.items() if preset_fields[name] != value},
        "seed": config.seed,
        "kernel": config.env.render.kernel,
        "num_envs": config.num_envs,
        "target_success": command.target_success,
        "seconds_to_target": reached["wall_seconds"] if reached else None,
        "env_steps_to_target": reached["env_steps"] if reached else None,
        "final_success": result.final_eval.get("success_rate"),
        "random_success": result.random_success,
        "wall_seconds": wall,
        "compile_seconds": result.compile_seconds,
        "first_epoch_seconds": result.first_epoch_seconds,
        "timeline": {name: round(seconds, 2) for name, seconds in result.timeline.items()},
        "evaluations_to_target": len(until_target),
        "evaluation_seconds_to_target": evaluation_seconds,
        "deferred_evaluations": result.deferred_evaluations,
        "env_steps": result.env_steps,
        "env_steps_per_s_learning_overall": learning_rate,
        "env_steps_per_s_learning_steady": steady,
        "env_steps_per_s_env_only": env_rate,
        "run_dir": str(run_dir),
    }
    for key, value in report.items():
        print(f"{key:>34}: {value}")
    if command.json_out:
        pathlib.Path(command.json_out).write_text(json.dumps(report, indent=2) + "\n")
    return 0
