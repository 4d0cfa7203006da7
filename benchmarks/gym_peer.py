"""Stable-Baselines3's DQN on the Gymnasium env against our trainer, on the CPU, in one run.

    mjx-peg bench gym [--env-steps 6144] [--eval-every 512] [--target-success 0.8] ...

Both learners train on the same simplified task (`BENCH_CONFIG`: the learning test's config in
tests/test_train.py: reach d <= 10 mm whatever the angle, 25 steps, 32x32 frames, gamma 0.8)
for the same budget of env steps, with settings as close as the two allow:

- ours: `train.loop.Trainer` (Double DQN, 16 MJX envs stepped as a batch inside one jitted
  epoch of 16 steps each, then 64 gradient steps);
- SB3: `stable_baselines3.DQN("CnnPolicy")` on 16 `PegTransferGymEnv`s (MuJoCo (C) physics and
  the same renderer) in a `DummyVecEnv`: the same Q-network shape (a features extractor built
  from the same `NetworkConfig`, no hidden layers after it), replay size, batch, learning rate,
  Adam's epsilon, gradient clip, Huber loss, discount, exploration schedule, learning start,
  `train_freq=16` vec-env steps with `gradient_steps=64` (the same replay ratio, 0.25), the
  target copied every `target_period / replay_ratio` env steps (`target_period` gradient
  steps), and the same reward processing (`paper_learning_reward`). What SB3 cannot match:
  its DQN is not Double DQN (its target takes the max of the target network), and its torch
  layers start from torch's initialisation rather than flax's.

Every `eval_every` env steps the clock stops and both greedy policies play the same
`eval_episodes` episodes on the MuJoCo (C) env (`MujocoPegTransferEnv.run_policy`, the same
seed each time, so the same starts for both). Reported per learner: wall-clock (evaluations
excluded; our compilation and SB3's model set-up included) to the first evaluation at or above
`target_success`, env-steps/s over the whole run, the curve, and, as context, env-only
throughput (random actions) of the same 16 envs on each side.

Needs the `gym` extra (gymnasium, stable-baselines3, torch).
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import json
import os
import pathlib
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_peg.config import EnvConfig, RenderConfig
from mjx_peg.mujoco_env import MujocoPegTransferEnv

BENCH_ENV = EnvConfig(render=RenderConfig(image_size=32, supersample=1), success_angle_deg=90.0, max_steps=25)
"""The simplified task of the learning test: success is d <= 10 mm within 25 steps, 32x32 frames."""


def bench_config(env_steps: int = 6144, seed: int = 0):
    """The learning test's TrainConfig (tests/test_train.py), for `env_steps` env steps.

    The reward processing is pinned to Eq. 1 with the wall-switch mask, the clip at 100 and a
    scale of 0.01 (`paper_learning_reward`), so SB3 can be given exactly the same rewards.
    """
    from train.config import NetworkConfig, TrainConfig

    return TrainConfig(
        env=BENCH_ENV,
        network=NetworkConfig(conv_features=(16, 16), conv_kernels=(4, 3), conv_strides=(2, 2), hidden=64),
        seed=seed,
        num_envs=16,
        rollout_steps=16,
        total_env_steps=env_steps,
        replay_ratio=0.25,
        batch_size=32,
        buffer_size=16384,
        learning_starts=1024,
        learning_rate=5e-4,
        target_period=200,
        epsilon_decay_steps=6000,
        gamma=0.8,
        reward_transform="paper",
        reward_scale=0.01,
        reward_clip=100.0,
        mask_wall_switches=True,
        eval_every=10**6,  # evaluations are this module's
        checkpoint_every=10**6,
    )


def paper_learning_reward(config, reward: float, wall_switch: bool) -> float:
    """The trainer's processing of Eq. 1 with `reward_transform="paper"`, for one step.

    Zero across a change of grasp wall within d_threshold (if `mask_wall_switches`), clipped to
    [-reward_clip, reward_clip] (if set), times `reward_scale`.
    """
    if config.reward_transform != "paper":
        raise ValueError(f"reward_transform: the benchmark gives SB3 'paper' rewards, got {config.reward_transform!r}")
    if config.mask_wall_switches and wall_switch:
        reward = 0.0
    if config.reward_clip is not None:
        reward = float(np.clip(reward, -config.reward_clip, config.reward_clip))
    return reward * config.reward_scale


@dataclasses.dataclass(frozen=True)
class GymBenchArgs:
    """Arguments of `mjx-peg bench gym`."""

    env_steps: int = 6144
    """Budget of env steps for each learner (all 16 envs together)."""
    eval_every: int = 512
    """Env steps between greedy evaluations; a multiple of 256 (one epoch, 16 envs x 16 steps)."""
    eval_episodes: int = 64
    """Episodes per evaluation, the same starts for both learners."""
    target_success: float = 0.8
    """Greedy success rate whose first crossing is timed."""
    seed: int = 0
    """Seed of both learners."""
    learners: tuple[str, ...] = ("ours", "sb3")
    """Which learners to run, in this order: "ours", "sb3"."""
    torch_threads: int | None = None
    """torch.set_num_threads for SB3 (None: torch's default, one per core)."""
    json_out: str | None = None
    """Also write the report to this JSON file."""

    def __post_init__(self):
        if self.env_steps < 256 or self.env_steps % 256:
            raise ValueError(f"env_steps: must be a positive multiple of 256, got {self.env_steps}")
        if self.eval_every < 256 or self.eval_every % 256:
            raise ValueError(f"eval_every: must be a positive multiple of 256, got {self.eval_every}")
        if self.eval_episodes < 1:
            raise ValueError(f"eval_episodes: must be positive, got {self.eval_episodes}")
        if not 0.0 < self.target_success <= 1.0:
            raise ValueError(f"target_success: must be in (0, 1], got {self.target_success}")
        unknown = set(self.learners) - {"ours", "sb3"}
        if not self.learners or unknown:
            raise ValueError(f"learners: choose from 'ours' and 'sb3', got {list(self.learners)}")
        if self.torch_threads is not None and self.torch_threads < 1:
            raise ValueError(f"torch_threads: must be positive, got {self.torch_threads}")


# --------------------------------------------------------------------------------------
# Evaluation and bookkeeping, shared by both learners
# --------------------------------------------------------------------------------------
_EVAL_SEED = 20261213


class _Clock:
    """Training wall-clock with evaluations cut out, and the curve of evaluations."""

    def __init__(self, evaluator: MujocoPegTransferEnv, episodes: int):
        self.evaluator, self.episodes = evaluator, episodes
        self.started = time.perf_counter()
        self.paused = 0.0
        self.curve: list[dict] = []

    def train_seconds(self) -> float:
        return time.perf_counter() - self.started - self.paused

    def evaluate(self, env_steps: int, policy_fn) -> float:
        tick = time.perf_counter()
        train_seconds = tick - self.started - self.paused
        results = self.evaluator.run_policy(policy_fn, self.episodes, seed=_EVAL_SEED)
        self.curve.append(
            {
                "env_steps": env_steps,
                "train_seconds": round(train_seconds, 2),
                "success_rate": results.success_rate,
                "mean_length": float(np.mean(results.length)),
                "final_distance_mm": float(np.mean(results.final_distance_mm)),
            }
        )
        self.paused += time.perf_counter() - tick
        return results.success_rate


def _summary(name: str, clock: _Clock, env_steps: int, target: float, extra: dict) -> dict:
    total = clock.train_seconds()
    reached = next((point for point in clock.curve if point["success_rate"] >= target), None)
    return {
        "learner": name,
        "seconds_to_target": reached["train_seconds"] if reached else None,
        "env_steps_to_target": reached["env_steps"] if reached else None,
        "final_success": clock.curve[-1]["success_rate"],
        "best_success": max(point["success_rate"] for point in clock.curve),
        "train_seconds": round(total, 2),
        "eval_seconds": round(clock.paused, 2),
        "env_steps": env_steps,
        "env_steps_per_s": env_steps / total,
        **extra,
        "curve": clock.curve,
    }


# --------------------------------------------------------------------------------------
# Ours
# --------------------------------------------------------------------------------------
def run_ours(config, args: GymBenchArgs, evaluator: MujocoPegTransferEnv, log=print) -> dict:
    """Trains with `train.loop.Trainer`, evaluating on the C env every `args.eval_every` steps."""
    from train.loop import Trainer

    clock = _Clock(evaluator, args.eval_episodes)
    trainer = Trainer(config, devices=jax.local_devices()[:1])
    act = jax.jit(lambda params, obs: jnp.argmax(trainer.network.apply(params, obs), axis=-1))
    state = trainer.init()
    epoch_seconds = []
    while int(state.env_steps) < config.total_env_steps:
        tick = time.perf_counter()
        state, _ = trainer.epoch(state)
        jax.block_until_ready(state.params)
        epoch_seconds.append(time.perf_counter() - tick)
        env_steps = int(state.env_steps)
        if env_steps % args.eval_every == 0 or env_steps >= config.total_env_steps:
            params = state.params
            success = clock.evaluate(env_steps, lambda obs, params=params: act(params, obs))
            log(f"  ours {env_steps:>6} env steps, {clock.train_seconds():6.1f} s: greedy success {success:.1%}")
    steady = config.steps_per_epoch * (len(epoch_seconds) - 1) / max(sum(epoch_seconds[1:]), 1e-9)
    extra = {
        "first_epoch_seconds_incl_compile": round(epoch_seconds[0], 2),
        "env_steps_per_s_after_first_epoch": steady,
        "grad_steps": int(state.grad_steps),
    }
    return _summary(
        "ours (train.loop.Trainer, Double DQN, MJX)", clock, int(state.env_steps), args.target_success, extra
    )


def mjx_env_only_rate(env_config: EnvConfig, num_envs: int = 16, steps: int = 16) -> float:
    """Env-steps/s of `num_envs` MJX envs stepping with random actions in one jitted scan (best of 3)."""
    from mjx_peg.env import make_env

    env = make_env(env_config)

    @jax.jit
    def run(states, key):
        def body(states, k):
            actions = jax.random.randint(k, (num_envs,), 0, env.num_actions)
            return jax.vmap(env.step)(states, actions), None

        return jax.lax.scan(body, states, jax.random.split(key, steps))[0]

    states = jax.jit(env.batch_reset, static_argnums=1)(jax.random.PRNGKey(0), num_envs)
    rounds = []
    for i in range(4):  # the first call compiles; the best of the other three counts
        tick = time.perf_counter()
        states = jax.block_until_ready(run(states, jax.random.PRNGKey(1 + i)))
        rounds.append(time.perf_counter() - tick)
    return num_envs * steps / min(rounds[1:])


# --------------------------------------------------------------------------------------
# Stable-Baselines3
# --------------------------------------------------------------------------------------
def _torch_extractor_class():
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class ConfigCNN(BaseFeaturesExtractor):
        """The torso of `train.networks.QNetwork` in torch: VALID convolutions, ReLU, a dense layer.

        Takes SB3's channel-first, already normalised images; its output feeds SB3's last linear
        layer (net_arch=[]), so the Q-network has the same layers and sizes as ours.
        """

        def __init__(self, observation_space, network):
            channels = observation_space.shape[0]
            layers, size = [], observation_space.shape[1]
            for features, kernel, stride in zip(
                network.conv_features, network.conv_kernels, network.conv_strides, strict=True
            ):
                layers += [torch.nn.Conv2d(channels, features, kernel, stride), torch.nn.ReLU()]
                channels, size = features, (size - kernel) // stride + 1
            super().__init__(observation_space, features_dim=network.hidden)
            self.torso = torch.nn.Sequential(
                *layers, torch.nn.Flatten(), torch.nn.Linear(channels * size * size, network.hidden), torch.nn.ReLU()
            )

        def forward(self, observations):
            return self.torso(observations)

    return ConfigCNN


def make_training_env(config):
    """One `PegTransferGymEnv` of `config.env` whose rewards are `paper_learning_reward`'s."""
    import gymnasium

    from mjx_peg.gym_env import PegTransferGymEnv

    class LearningReward(gymnasium.Wrapper):
        """The trainer's reward processing; `info["eq1_reward"]` keeps the env's reward."""

        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            self._side = info["grasp_side"]
            return obs, info

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            switch = info["grasp_side"] != self._side and info["distance_mm"] <= config.env.d_threshold_mm
            self._side = info["grasp_side"]
            info = {**info, "eq1_reward": reward}
            return obs, paper_learning_reward(config, reward, switch), terminated, truncated, info

    return LearningReward(PegTransferGymEnv(config.env))


def sb3_dqn(config, vec_env, seed: int):
    """`stable_baselines3.DQN("CnnPolicy")` with the settings closest to `config`'s."""
    from stable_baselines3 import DQN

    steps_per_update = config.num_envs * config.rollout_steps
    return DQN(
        "CnnPolicy",
        vec_env,
        learning_rate=config.learning_rate,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        tau=1.0,  # a hard copy ...
        target_update_interval=round(config.target_period / config.replay_ratio),  # ... every target_period updates
        gamma=config.gamma,
        train_freq=(config.rollout_steps, "step"),  # vec-env steps: num_envs * rollout_steps transitions
        gradient_steps=max(1, round(config.replay_ratio * steps_per_update)),
        exploration_fraction=min(1.0, config.epsilon_decay_steps / config.total_env_steps),
        exploration_initial_eps=config.epsilon_start,
        exploration_final_eps=config.epsilon_end,
        max_grad_norm=config.max_grad_norm,
        policy_kwargs=dict(
            features_extractor_class=_torch_extractor_class(),
            features_extractor_kwargs=dict(network=config.network),
            net_arch=[],
            optimizer_kwargs=dict(eps=1e-8),  # optax's Adam epsilon (SB3's default is 1e-5)
        ),
        seed=seed,
        device="cpu",
        verbose=0,
    )


def run_sb3(config, args: GymBenchArgs, evaluator: MujocoPegTransferEnv, log=print) -> dict:
    """Trains SB3's DQN on 16 C-MuJoCo gym envs, evaluating every `args.eval_every` env steps."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    if args.torch_threads is not None:
        torch.set_num_threads(args.torch_threads)
    clock = _Clock(evaluator, args.eval_episodes)
    vec_env = DummyVecEnv([lambda: make_training_env(config)] * config.num_envs)
    model = sb3_dqn(config, vec_env, args.seed)

    def policy_fn(obs):
        return model.predict(obs, deterministic=True)[0]

    class Evaluate(BaseCallback):
        """Evaluates at the start of a rollout: after the updates on everything collected so far."""

        def _on_rollout_start(self) -> None:
            steps = self.model.num_timesteps
            if steps and steps % args.eval_every == 0 and (not clock.curve or clock.curve[-1]["env_steps"] < steps):
                success = clock.evaluate(steps, policy_fn)
                log(f"  sb3  {steps:>6} env steps, {clock.train_seconds():6.1f} s: greedy success {success:.1%}")

        def _on_step(self) -> bool:
            return True

    model.learn(total_timesteps=config.total_env_steps, callback=Evaluate())
    if not clock.curve or clock.curve[-1]["env_steps"] < model.num_timesteps:
        success = clock.evaluate(model.num_timesteps, policy_fn)
        log(f"  sb3  {model.num_timesteps:>6} env steps, {clock.train_seconds():6.1f} s: greedy success {success:.1%}")
    extra = {"grad_steps": int(model._n_updates), "torch_threads": torch.get_num_threads()}
    return _summary(
        "SB3 DQN (CnnPolicy, MuJoCo C gym envs)", clock, int(model.num_timesteps), args.target_success, extra
    )


def gym_env_only_rate(config, vec_steps: int = 32) -> float:
    """Env-steps/s of the SB3 side's `DummyVecEnv` of 16 gym envs with random actions (best of 3)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    vec_env = DummyVecEnv([lambda: make_training_env(config)] * config.num_envs)
    vec_env.seed(0)
    vec_env.reset()
    rng = np.random.default_rng(0)
    rounds = []
    for _ in range(3):
        tick = time.perf_counter()
        for _ in range(vec_steps):
            vec_env.step(rng.integers(0, 27, config.num_envs))
        rounds.append(time.perf_counter() - tick)
    return config.num_envs * vec_steps / min(rounds)


# --------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------
def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def _host() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "load_average": [round(x, 2) for x in os.getloadavg()]}


def run_gym_bench(args: GymBenchArgs, log=print) -> dict:
    """Runs the learners of `args` one after the other and returns the report."""
    import torch

    config = bench_config(args.env_steps, args.seed)
    device = jax.devices()[0]
    report = {
        "benchmark": "gym",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "device": {"jax": f"{device.platform}:{device.device_kind}", "torch": "cpu", "host": _host()},
        "versions": {
            name: _version(name) for name in ("jax", "mujoco", "mujoco-mjx", "torch", "stable-baselines3", "gymnasium")
        },
        "args": dataclasses.asdict(args),
        "task": "EnvConfig(render=RenderConfig(image_size=32, supersample=1), success_angle_deg=90, max_steps=25)",
    }
    # The evaluator compiles the renderer both sides' C envs share (outside both clocks).
    evaluator = MujocoPegTransferEnv(config.env)
    rng = np.random.default_rng(args.seed)
    random_policy = evaluator.run_policy(lambda obs: rng.integers(0, 27), args.eval_episodes, seed=_EVAL_SEED)
    report["random_policy_success"] = random_policy.success_rate
    log(f"bench gym: random policy {random_policy.success_rate:.1%} on the {args.eval_episodes} evaluation episodes")
    report["results"] = []
    for learner in args.learners:
        log(f"bench gym: {learner}, {config.total_env_steps} env steps")
        run = run_ours if learner == "ours" else run_sb3
        report["results"].append(run(config, args, evaluator, log))
    if "sb3" in args.learners:
        report["gym_env_only_steps_per_s"] = gym_env_only_rate(config)
    if "ours" in args.learners:
        report["mjx_env_only_steps_per_s"] = mjx_env_only_rate(config.env, config.num_envs)
    report["device"]["host"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    report["device"]["torch_threads"] = torch.get_num_threads()
    return report


def format_report(report: dict) -> str:
    """The report's table, as printed."""
    target = report["args"]["target_success"]
    lines = [
        f"{'learner':<42} {'s to ' + format(target, '.0%'):>8} {'steps to':>8} {'final':>6} {'best':>6} "
        f"{'train s':>8} {'env-steps/s':>11}",
    ]
    for r in report["results"]:
        to_target = "-" if r["seconds_to_target"] is None else f"{r['seconds_to_target']:.1f}"
        steps = "-" if r["env_steps_to_target"] is None else str(r["env_steps_to_target"])
        lines.append(
            f"{r['learner']:<42} {to_target:>8} {steps:>8} {r['final_success']:>6.1%} {r['best_success']:>6.1%} "
            f"{r['train_seconds']:>8.1f} {r['env_steps_per_s']:>11.0f}"
        )
    lines.append(f"random policy success: {report['random_policy_success']:.1%}")
    for key, label in (("mjx_env_only_steps_per_s", "MJX, 16 envs, jit scan"), ("gym_env_only_steps_per_s", "gym")):
        if key in report:
            lines.append(f"env only, random actions ({label}): {report[key]:,.0f} env-steps/s")
    host = report["device"]["host"]
    lines.append(
        f"device: {report['device']['jax']} / torch cpu ({report['device']['torch_threads']} threads); {host['cpu']}, "
        f"{host['cores']} cores, load average {host['load_average']} -> {host['load_average_end']}"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """`mjx-peg bench gym [ARGS]` (see `--help`)."""
    from mjx_peg.usage import parse_dataclass_args

    args = parse_dataclass_args(GymBenchArgs, sys.argv[1:] if argv is None else argv, prog="mjx-peg bench gym")
    if args is None:
        return 0
    report = run_gym_bench(args)
    print(format_report(report))
    if args.json_out:
        pathlib.Path(args.json_out).write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json_out}")
    return 0


if __name__ == "__main__":
    from mjx_peg.cli import main as cli_main

    sys.exit(cli_main(["bench", "gym", *sys.argv[1:]]))  # one-line errors, exit 2
