"""`mjx-peg bench memory`: device bytes per env and per replay transition, and what fits.

Reads XLA's own accounting of the compiled programs (`Compiled.memory_analysis()`: argument,
output, temporary and aliased bytes), so nothing has to be allocated to predict:

- **Env step.** The jitted, vmapped env step (physics, render, frame stack; its state donated,
  as in training) is compiled at two batch sizes; its peak is linear in N, and the line's
  slope and intercept give the largest N that fits the device's memory.
- **Replay.** Bytes per transition are exact (one frame and five scalars). The training
  epoch of a preset is compiled once; its peak less its replay buffer is what the rest of
  training needs, and the memory left over gives the largest buffer at that preset's N.

`--verify` then allocates both predictions (rounded down) and runs them once, and reports the
allocator's peak. The memory available is the device allocator's limit (`memory_stats()`), or
`--memory-gb` (on CPU: the machine's physical memory).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import pathlib

import jax
import numpy as np

from train.config import PRESETS, TrainConfig

_GIB = 2**30


@dataclasses.dataclass(frozen=True)
class MemoryBenchCommand:
    """Benchmark memory: bytes per env and per transition; the largest N and buffer."""

    preset: str = "gpu"
    """Training preset whose env, network and N are measured."""
    probe_envs: tuple[int, int] | None = None
    """Two batch sizes at which the env step is compiled (None: 1024 4096; 4 16 on CPU)."""
    memory_gb: float | None = None
    """Memory to fit in, GiB (None: the device allocator's limit; physical memory on CPU)."""
    verify: bool = False
    """Allocate the largest N and buffer found and run them once."""
    json_out: str | None = None
    """Also write the results to this JSON file."""


@dataclasses.dataclass(frozen=True)
class ProgramBytes:
    """XLA's accounting of one compiled program, in bytes."""

    arguments: int
    outputs: int
    temporaries: int
    aliased: int

    @property
    def peak(self) -> int:
        """Bytes live at once: inputs, outputs (less those written in place of a donated input), temporaries."""
        return self.arguments + self.outputs - self.aliased + self.temporaries

    @classmethod
    def of(cls, compiled) -> ProgramBytes:
        analysis = compiled.memory_analysis()
        return cls(
            arguments=int(analysis.argument_size_in_bytes),
            outputs=int(analysis.output_size_in_bytes),
            temporaries=int(analysis.temp_size_in_bytes),
            aliased=int(analysis.alias_size_in_bytes),
        )


def tree_bytes(tree) -> int:
    """Bytes of every array (or ShapeDtypeStruct) leaf of a pytree."""
    return sum(int(np.prod(leaf.shape)) * np.dtype(leaf.dtype).itemsize for leaf in jax.tree.leaves(tree))


def device_memory_bytes(memory_gb: float | None) -> tuple[int, str]:
    """The memory to fit in and where the figure comes from."""
    if memory_gb is not None:
        return int(memory_gb * _GIB), "--memory-gb"
    stats = jax.devices()[0].memory_stats() or {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"]), "allocator bytes_limit"
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")), "physical memory"


def _jit_env_step(env):
    """The batched env step as training runs it: jitted, its states donated."""
    return jax.jit(lambda states, actions: jax.vmap(env.step)(states, actions), donate_argnums=0)


def _env_step_program(env, num_envs: int):
    step = _jit_env_step(env)
    states = jax.eval_shape(functools.partial(env.batch_reset, num_envs=num_envs), jax.random.PRNGKey(0))
    actions = jax.ShapeDtypeStruct((num_envs,), np.int32)
    return step, states, actions


def env_step_line(env, probe_envs: tuple[int, int]) -> dict:
    """Peak bytes of the env step at two N: bytes per env (slope) and fixed bytes (intercept)."""
    peaks = []
    for num_envs in probe_envs:
        step, states, actions = _env_step_program(env, num_envs)
        peaks.append(ProgramBytes.of(step.lower(states, actions).compile()).peak)
    (n0, n1), (p0, p1) = probe_envs, peaks
    per_env = (p1 - p0) / (n1 - n0)
    return {
        "probe_envs": list(probe_envs),
        "probe_peak_bytes": peaks,
        "state_bytes_per_env": tree_bytes(states) / n1,
        "peak_bytes_per_env": per_env,
        "fixed_bytes": p0 - per_env * n0,
    }


def epoch_bytes(config: TrainConfig) -> dict:
    """The training epoch's peak, its replay's share, and bytes per transition.

    The epoch runs as two programs, one after the other (`Trainer.epoch`); its peak is the
    larger of theirs."""
    from train.loop import Trainer

    trainer = Trainer(config, devices=jax.devices()[:1])
    shapes = trainer.initial_shapes()
    halves = {name: ProgramBytes.of(lowered.compile()) for name, lowered in trainer.lower_epoch(shapes).items()}
    program = max(halves.values(), key=lambda bytes_: bytes_.peak)
    replay_bytes = tree_bytes(shapes.replay)
    return {
        "num_envs": config.num_envs,
        "buffer_size": trainer.replay.steps_per_env * trainer.replay.num_envs,  # transitions stored
        "bytes_per_transition": trainer.replay.bytes_per_transition(),
        "replay_bytes": replay_bytes,
        "epoch_peak_bytes": program.peak,
        "epoch_bytes_besides_replay": program.peak - replay_bytes,
        "epoch_program": dataclasses.asdict(program),
        "epoch_halves_peak_bytes": {name: bytes_.peak for name, bytes_ in halves.items()},
    }


def _round_down(value: float, multiple: int) -> int:
    """`value` rounded down to a multiple of `multiple`; 0 when below it."""
    return max(0, int(value // multiple * multiple))


def verify_env(env, num_envs: int) -> dict:
    """Resets and steps `num_envs` envs once; the allocator's peak, or the error."""
    step = _jit_env_step(env)
    try:
        states = jax.jit(env.batch_reset, static_argnums=1)(jax.random.PRNGKey(0), num_envs)
        states = jax.block_until_ready(step(states, np.zeros(num_envs, np.int32)))
        del states
    except Exception as error:  # an allocation failure is the measurement
        return {"num_envs": num_envs, "ran": False, "error": str(error).splitlines()[0][:300]}
    return {"num_envs": num_envs, "ran": True, "peak_bytes_in_use": _peak_in_use()}


def verify_buffer(config: TrainConfig, buffer_size: int) -> dict:
    """Builds the preset's trainer with `buffer_size` and runs one epoch; the allocator's peak, or the error."""
    from train.loop import Trainer

    config = dataclasses.replace(config, buffer_size=buffer_size, learning_starts=0)
    try:
        trainer = Trainer(config, devices=jax.devices()[:1])
        state, _ = trainer.epoch(trainer.init())
        jax.block_until_ready(state)
        del state
    except Exception as error:  # an allocation failure is the measurement
        return {"buffer_size": buffer_size, "ran": False, "error": str(error).splitlines()[0][:300]}
    return {"buffer_size": buffer_size, "ran": True, "peak_bytes_in_use": _peak_in_use()}


def _peak_in_use() -> int | None:
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def run_memory_bench(command: MemoryBenchCommand, log=print) -> dict:
    """Measures, predicts and (with `verify`) checks; returns the report."""
    from mjx_peg import make_env

    config = PRESETS[command.preset]
    device = jax.devices()[0]
    probe = command.probe_envs or ((4, 16) if device.platform == "cpu" else (1024, 4096))
    available, source = device_memory_bytes(command.memory_gb)
    env = make_env(config.env)
    log(f"bench memory: {device.platform}:{device.device_kind}, {available / _GIB:.1f} GiB ({source})")
    line = env_step_line(env, probe)
    largest_envs = _round_down((available - line["fixed_bytes"]) / line["peak_bytes_per_env"], probe[0])
    epoch = epoch_bytes(config)
    spare = available - epoch["epoch_bytes_besides_replay"]
    largest_buffer = _round_down(spare / epoch["bytes_per_transition"], config.num_envs)
    report = {
        "device": f"{device.platform}:{device.device_kind}",
        "available_bytes": available,
        "available_source": source,
        "preset": command.preset,
        "image_size": config.env.render.image_size,
        "env_step": line,
        "largest_num_envs": largest_envs,
        "epoch": epoch,
        "largest_buffer_size": largest_buffer,
    }
    if command.verify and largest_envs:
        report["verify_env"] = verify_env(env, largest_envs)
    if command.verify and largest_buffer:
        report["verify_buffer"] = verify_buffer(config, largest_buffer)
    log(format_report(report))
    return report


def format_report(report: dict) -> str:
    line, epoch = report["env_step"], report["epoch"]
    rows = [
        f"device {report['device']}, {report['available_bytes'] / _GIB:.1f} GiB ({report['available_source']})",
        f"env step ({report['image_size']}x{report['image_size']}): state {line['state_bytes_per_env'] / 1024:.1f} KiB"
        f" per env, peak {line['peak_bytes_per_env'] / 1024:.1f} KiB per env + {line['fixed_bytes'] / 2**20:.1f} MiB"
        f" (compiled at N = {line['probe_envs'][0]} and {line['probe_envs'][1]})",
        f"  largest N that fits: {report['largest_num_envs']:,}",
        f"replay: {epoch['bytes_per_transition']} B per transition; preset {report['preset']!r} epoch at N ="
        f" {epoch['num_envs']}: peak {epoch['epoch_peak_bytes'] / _GIB:.2f} GiB, of which replay"
        f" {epoch['replay_bytes'] / _GIB:.2f} GiB ({epoch['buffer_size']:,} transitions)",
        f"  largest buffer that fits beside it: {report['largest_buffer_size']:,} transitions"
        f" ({report['largest_buffer_size'] * epoch['bytes_per_transition'] / _GIB:.1f} GiB)",
    ]
    for key in ("verify_env", "verify_buffer"):
        if key in report:
            check = report[key]
            what = {k: v for k, v in check.items() if k not in ("ran", "peak_bytes_in_use", "error")}
            if check["ran"]:
                peak = check["peak_bytes_in_use"]
                in_use = f", peak in use {peak / _GIB:.2f} GiB" if peak else ""
                rows.append(f"  verified {what}: ran{in_use}")
            else:
                rows.append(f"  verified {what}: FAILED: {check['error']}")
    return "\n".join(rows)


def main(argv: list[str]) -> int:
    from mjx_peg.usage import UsageError, parse_dataclass_args

    command = parse_dataclass_args(MemoryBenchCommand, argv, prog="mjx-peg bench memory")
    if command is None:
        return 0
    if command.preset not in PRESETS:
        raise UsageError(f"--preset: unknown preset {command.preset!r}; choose one of {sorted(PRESETS)}")
    if command.probe_envs is not None and not 0 < command.probe_envs[0] < command.probe_envs[1]:
        raise UsageError(f"--probe-envs: need two increasing positive sizes, got {list(command.probe_envs)}")
    if command.memory_gb is not None and command.memory_gb <= 0:
        raise UsageError(f"--memory-gb: must be positive, got {command.memory_gb}")
    report = run_memory_bench(command)
    if command.json_out:
        path = pathlib.Path(command.json_out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=2) + "\n")
    return 0
