"""Sim-to-sim: one policy on the MJX env it was trained in and on MuJoCo (C) physics.

Both sides run the same sequence of episodes (one env seeded with `jax.random.key(seed)` and
auto-reset), the same renderer and the same greedy policy, so their outcomes can be compared
episode by episode. By default the MuJoCo side simulates the full scene (contacts, gravity,
the constraint solver) that the training model leaves out.

    python3 -m train.sim_to_sim checkpoints/ddqn-gpu --episodes 300
"""

from __future__ import annotations

import dataclasses
import sys
import time

import jax
import numpy as np
import tyro

from mjx_peg.env import PegTransferEnv
from mjx_peg.mujoco_env import EpisodeResults, MujocoPegTransferEnv
from train.checkpoint import Policy


def run_mjx(policy: Policy, episodes: int, seed: int) -> EpisodeResults:
    """The greedy policy on one MJX env seeded with `jax.random.key(seed)`, episode after episode."""
    if episodes < 1:
        raise ValueError(f"episodes: must be positive, got {episodes}")
    env = PegTransferEnv(policy.env_config)

    @jax.jit
    def step(state):
        action = policy.act(state.obs).astype(np.int32)
        return env.step(state, action)

    state = jax.jit(env.reset)(jax.random.key(seed))
    columns = {field.name: [] for field in dataclasses.fields(EpisodeResults)}
    total = 0.0
    while len(columns["success"]) < episodes:
        state = step(state)  # after a finished episode, this call starts the next one
        total += float(state.reward)
        if bool(state.done):
            columns["success"].append(bool(state.terminated))
            columns["length"].append(int(state.step_count))
            columns["episode_return"].append(total)
            columns["final_distance_mm"].append(float(state.distance_mm))
            columns["final_angle_deg"].append(float(state.angle_error_deg))
            columns["position"].append(int(state.position))
            total = 0.0
    dtypes = {"success": bool, "length": np.int32, "position": np.int32}
    return EpisodeResults(**{k: np.asarray(v, dtypes.get(k, np.float64)) for k, v in columns.items()})


def run_mujoco(policy: Policy, episodes: int, seed: int, contacts: bool = True) -> EpisodeResults:
    """The same episodes on MuJoCo (C) physics (the full scene if `contacts`)."""
    env = MujocoPegTransferEnv(policy.env_config, contacts=contacts)
    return env.run_policy(jax.jit(policy.act), episodes, seed)


@dataclasses.dataclass(frozen=True)
class SimToSim:
    """Both sides' outcomes on the same episodes."""

    mjx: EpisodeResults
    mujoco: EpisodeResults

    @property
    def gap(self) -> float:
        """MuJoCo's success rate minus MJX's, in [-1, 1]."""
        return self.mujoco.success_rate - self.mjx.success_rate

    @property
    def outcome_agreement(self) -> float:
        """Fraction of episodes with the same outcome (success or not) on both sides."""
        return float(np.mean(self.mjx.success == self.mujoco.success))


def compare(policy: Policy, episodes: int, seed: int = 0, contacts: bool = True) -> SimToSim:
    """Runs `episodes` episodes on both sides from the same starts."""
    return SimToSim(mjx=run_mjx(policy, episodes, seed), mujoco=run_mujoco(policy, episodes, seed, contacts))


@dataclasses.dataclass(frozen=True)
class SimToSimCommand:
    """Success of a checkpoint on MJX against MuJoCo (C) physics, on the same episodes."""

    checkpoint: tyro.conf.Positional[str]
    """A policy folder (or a run folder, for its policy/)."""
    episodes: int = 300
    """Episodes on each side."""
    seed: int = 0
    """Seed of the episode sequence."""
    contacts: bool = True
    """Simulate the full scene (contacts, gravity, constraints) on the MuJoCo side."""


def main(argv: list[str] | None = None) -> int:
    """Prints both success rates, their gap and the per-episode agreement."""
    from train.checkpoint import CheckpointError, load_policy

    command = tyro.cli(SimToSimCommand, args=sys.argv[1:] if argv is None else argv, prog="python3 -m train.sim_to_sim")
    try:
        policy = load_policy(command.checkpoint)
    except CheckpointError as error:
        print(f"sim_to_sim: {error}", file=sys.stderr)
        return 2
    if command.episodes < 1:
        print("sim_to_sim: --episodes: must be positive", file=sys.stderr)
        return 2
    started = time.perf_counter()
    result = compare(policy, command.episodes, command.seed, command.contacts)
    device = jax.devices()[0]
    physics = "full scene (contacts, gravity, constraints)" if command.contacts else "training model"
    print(f"checkpoint {command.checkpoint}: {command.episodes} episodes, seed {command.seed}, {device.device_kind}")
    print(f"  MJX (training model):           success {result.mjx.success_rate:.1%}")
    print(f"  MuJoCo (C), {physics}: success {result.mujoco.success_rate:.1%}")
    print(f"  gap {result.gap * 100:+.1f} points; same outcome in {result.outcome_agreement:.1%} of episodes")
    print(f"  {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
