"""A/B of the `cpu` preset's gradient step: the network before `FrameConv` against the current one.

Both networks are compiled in one process and timed in turns (one epoch's scan of 64 gradient
steps on a full replay of random frames), so a host whose speed drifts slows both alike.
Usage: python3 docs/runs/2026-12-22-frame-conv-ab.py [ROUNDS] (run from the repository root).
"""

import dataclasses
import importlib.util
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

import jax

import mjx_peg  # noqa: F401  (XLA flags before JAX starts)
from benchmarks.learner import filled_replay
from train.config import PRESETS
from train.loop import Trainer

BEFORE = "fe6a8fb"  # the commit before FrameConv


def network_module_at(commit: str):
    source = subprocess.run(["git", "show", f"{commit}:train/networks.py"], check=True, capture_output=True, text=True)
    path = pathlib.Path(tempfile.mkdtemp()) / "networks_before.py"
    path.write_text(source.stdout)
    spec = importlib.util.spec_from_file_location("networks_before", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # flax's dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def main(rounds: int) -> None:
    config = PRESETS["cpu"]
    after = Trainer(config, devices=jax.devices()[:1])
    network = after.network
    old_network = network_module_at(BEFORE).QNetwork(config.network, network.num_actions, network.aux_outputs)
    before = Trainer(
        config, devices=jax.devices()[:1], algorithm=dataclasses.replace(after.algorithm, network=old_network)
    )
    learner = after.algorithm.init(jax.random.PRNGKey(0))  # the same params fit both networks
    replay = filled_replay(after, jax.random.PRNGKey(1))
    learn = {
        name: jax.jit(trainer.learn).lower(learner, replay, jax.random.PRNGKey(2)).compile()
        for name, trainer in (("before", before), ("FrameConv", after))
    }
    losses = {name: float(f(learner, replay, jax.random.PRNGKey(3))[1].loss) for name, f in learn.items()}
    seconds = {name: [] for name in learn}
    for k in range(rounds):
        for name, f in learn.items():
            tick = time.perf_counter()
            jax.block_until_ready(f(learner, replay, jax.random.PRNGKey(4 + k)))
            seconds[name].append(time.perf_counter() - tick)
    steps = config.updates_per_epoch
    print(f"device: {jax.devices()[0].device_kind}; {rounds} rounds of {steps} gradient steps each")
    for name, times in seconds.items():
        print(
            f"{name:>9}: {1e3 * statistics.median(times) / steps:.1f} ms per gradient step (median), "
            f"{1e3 * min(times) / steps:.1f} (fastest); mean loss of the first epoch {losses[name]:.6f}"
        )


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10)
