"""`mjx-peg bench learner`: gradient steps per second of the Q-network's variants.

Times `Trainer.learn`, the epoch's scan of `updates_per_epoch` Double DQN gradient steps,
exactly as an epoch runs it, on a full replay buffer of random frames, for each compute dtype
and convolution implementation asked for (`NetworkConfig.dtype`, `NetworkConfig.conv_impl`).
Each variant is compiled first; the figure is the median of `repeats` timed calls. It also
reports the network's FLOPs per gradient step (five forward passes' worth: the online network
on s with its backward pass, the online and target networks on s') and the env-steps/s that
the learner alone allows at the preset's replay ratio.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import pathlib
import statistics
import time

import jax
import jax.numpy as jnp

from train.config import CONV_IMPLS, NETWORK_DTYPES, PRESETS, TrainConfig

FORWARD_PASSES_PER_STEP = 5  # online on s (and backward, about 2 more), online and target on s'


@dataclasses.dataclass(frozen=True)
class LearnerBenchCommand:
    """Benchmark the learner: gradient steps/s of each network variant, on one device."""

    preset: str = "gpu"
    """Training preset whose network, batch, replay and gradient steps per epoch are timed."""
    dtypes: tuple[str, ...] = NETWORK_DTYPES
    """Compute dtypes to time."""
    conv_impls: tuple[str, ...] = CONV_IMPLS
    """Convolution implementations to time."""
    batch_size: int | None = None
    """Override the preset's batch size."""
    repeats: int = 5
    """Timed calls per variant (after one untimed call)."""
    json_out: str | None = None
    """Also write the results to this JSON file."""


def filled_replay(trainer, rng):
    """The trainer's replay buffer, every slot written with random frames."""
    replay = trainer.replay.init()
    frames = jax.random.randint(rng, replay.items.frame.shape, 0, 256, jnp.int32).astype(jnp.uint8)
    items = replay.items.replace(frame=frames, is_reset=jnp.zeros_like(replay.items.is_reset))
    return replay.replace(items=items, count=jnp.asarray(trainer.replay.steps_per_env, jnp.int32))


def time_learner(config: TrainConfig, repeats: int) -> dict:
    """Compiles and times one epoch's gradient steps for `config` on the first device."""
    from train.loop import Trainer
    from train.networks import forward_flops

    trainer = Trainer(config, devices=jax.devices()[:1])
    render = config.env.render
    learner = trainer.algorithm.init(jax.random.PRNGKey(0))  # fresh params, the target a copy
    replay = filled_replay(trainer, jax.random.PRNGKey(1))
    tick = time.perf_counter()
    learn = jax.jit(trainer.learn).lower(learner, replay, jax.random.PRNGKey(2)).compile()
    compile_s = time.perf_counter() - tick
    jax.block_until_ready(learn(learner, replay, jax.random.PRNGKey(3)))
    seconds = []
    for k in range(repeats):
        tick = time.perf_counter()
        _, metrics = jax.block_until_ready(learn(learner, replay, jax.random.PRNGKey(4 + k)))
        seconds.append(time.perf_counter() - tick)
    steps = config.updates_per_epoch
    step_s = statistics.median(seconds) / steps
    flops = (
        FORWARD_PASSES_PER_STEP
        * config.batch_size
        * forward_flops(config.network, render.image_size, render.frame_stack, trainer.env.num_actions)
    )
    return {
        "dtype": config.network.dtype,
        "conv_impl": config.network.conv_impl,
        "batch_size": config.batch_size,
        "gradient_steps": steps,
        "compile_s": compile_s,
        "ms_per_gradient_step": 1e3 * step_s,
        "gradient_steps_per_s": 1.0 / step_s,
        "transitions_per_s": config.batch_size / step_s,
        "tflop_per_s": flops / step_s / 1e12,
        "gflop_per_gradient_step": flops / 1e9,
        "learner_bound_env_steps_per_s": 1.0 / step_s / config.replay_ratio,
        "loss_finite": bool(jnp.isfinite(metrics.loss)),
        "round_seconds": seconds,
    }


def main(argv: list[str]) -> int:
    from mjx_peg.usage import UsageError, parse_dataclass_args

    command = parse_dataclass_args(LearnerBenchCommand, argv, prog="mjx-peg bench learner")
    if command is None:
        return 0
    if command.preset not in PRESETS:
        raise UsageError(f"--preset: unknown preset {command.preset!r}; choose one of {sorted(PRESETS)}")
    if command.repeats < 1:
        raise UsageError("--repeats: must be at least 1")
    preset = PRESETS[command.preset]
    if command.batch_size is not None:
        preset = dataclasses.replace(preset, batch_size=command.batch_size)  # validated by TrainConfig
    configs = [
        dataclasses.replace(preset, network=dataclasses.replace(preset.network, dtype=dtype, conv_impl=impl))
        for dtype, impl in itertools.product(command.dtypes, command.conv_impls)
    ]
    device = jax.devices()[0]
    print(f"device: {device.platform}:{device.device_kind}; preset {command.preset}, batch {preset.batch_size}")
    results = []
    for config in configs:
        result = time_learner(config, command.repeats)
        results.append(result)
        print(
            f"{result['dtype']:>9} {result['conv_impl']:>14}: "
            f"{result['ms_per_gradient_step']:.3f} ms per gradient step, "
            f"{result['transitions_per_s']:,.0f} transitions/s, {result['tflop_per_s']:.3g} TFLOP/s, "
            f"learner-bound {result['learner_bound_env_steps_per_s']:,.0f} env-steps/s "
            f"(compiled in {result['compile_s']:.1f} s)"
        )
    if command.json_out:
        report = {
            "benchmark": "learner",
            "device": f"{device.platform}:{device.device_kind}",
            "versions": {"jax": jax.__version__},
            "preset": command.preset,
            "results": results,
        }
        pathlib.Path(command.json_out).write_text(json.dumps(report, indent=2) + "\n")
    return 0
