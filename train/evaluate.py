"""Evaluating a trained policy without its training run: success tables, final frames, curves.

What `mjx-peg eval` prints and what `notebooks/evaluate_checkpoint.ipynb` draws, as functions
of a `train.checkpoint.Policy` (or a run folder's logs), on whatever device JAX has.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import json
import pathlib
import time
from collections.abc import Callable

import jax
import numpy as np

from mjx_peg import make_env
from mjx_peg.renderer import geom_poses
from train.checkpoint import Policy
from train.evaluation import Evaluator, random_policy_success
from train.logs import eval_summary


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """A greedy evaluation of a policy and the random policy's success on the same starts."""

    summary: dict
    """`train.logs.eval_summary`: overall and per start position."""
    random_success: float
    """Success rate of the uniformly random policy, same number of episodes and seed."""
    episodes: int
    seed: int


def policy_evaluator(policy: Policy, **env_overrides) -> Evaluator:
    """The evaluations of the policy's network on its env (with `env_overrides`), on the default device."""
    env = make_env(dataclasses.replace(policy.env_config, **env_overrides) if env_overrides else policy.env_config)
    return Evaluator(env, policy.network.apply)


def evaluate_policy(
    policy: Policy, episodes: int = 256, seed: int = 12345, progress: Callable[..., None] | None = None
) -> Evaluation:
    """The greedy policy on `episodes` fresh episodes (all start positions, random yaws), and
    the random policy on as many.

    `progress(phase)` is called as each phase starts and `progress(phase, seconds)` as it ends.
    """
    if episodes <= 0:
        raise ValueError(f"episodes: must be positive, got {episodes}")
    report = progress or (lambda *_: None)

    def phase(name: str, run: Callable):
        report(name)
        tick = time.perf_counter()
        value = run()
        report(name, time.perf_counter() - tick)
        return value

    evaluator = policy_evaluator(policy)
    result = phase(
        f"greedy policy: compiling and running {episodes} episodes",
        lambda: evaluator.evaluate(policy.params, seed=seed, num_episodes=episodes),
    )
    summary = eval_summary(result, policy.env_config.start_positions)
    baseline = phase(
        f"random policy: {episodes} episodes",
        lambda: random_policy_success(evaluator, seed, episodes, params=policy.params),
    )
    return Evaluation(summary=summary, random_success=baseline, episodes=episodes, seed=seed)


@dataclasses.dataclass(frozen=True)
class FinalFrame:
    """The last state of one greedy episode from one start position."""

    position: int
    success: bool
    steps: int
    distance_mm: float
    angle_error_deg: float
    camera_frame: np.ndarray
    """(height, width) uint8: the whole endoscope frame, one ray per pixel."""
    observation: np.ndarray
    """(image_size, image_size, frame_stack) uint8: what the policy saw last."""


def final_frames(policy: Policy, seed: int = 0, positions: tuple[int, ...] | None = None) -> list[FinalFrame]:
    """One greedy episode per start position (the paper's Fig. 1 c), each run to its end."""
    positions = positions or policy.env_config.start_positions
    frames = []
    for position in positions:
        env = make_env(dataclasses.replace(policy.env_config, start_positions=(position,)))
        step = jax.jit(lambda state, env=env: env.step(state, policy.act(state.obs[None])[0].astype(np.int32)))
        state = jax.jit(env.reset)(jax.random.PRNGKey(seed))
        while not bool(state.done):
            state = step(state)
        frames.append(
            FinalFrame(
                position=int(state.position),
                success=bool(state.terminated),
                steps=int(state.step_count),
                distance_mm=float(state.distance_mm),
                angle_error_deg=float(state.angle_error_deg),
                camera_frame=np.asarray(env.renderer.full_frame(*geom_poses(env.physics(state)))),
                observation=np.asarray(state.obs),
            )
        )
    return frames


def read_episodes(run_dir: str | pathlib.Path) -> dict[str, np.ndarray]:
    """A run's `episodes.csv` (or `episodes.csv.gz`, as shipped checkpoints keep it) as columns
    (episode, return, length, success, position, ...)."""
    path = pathlib.Path(run_dir) / "episodes.csv"
    if not path.is_file() and path.with_suffix(".csv.gz").is_file():
        path = path.with_suffix(".csv.gz")
    if not path.is_file():
        raise FileNotFoundError(f"run {run_dir}: no episodes.csv")
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no episodes")
    return {name: np.array([float(row[name]) for row in rows]) for name in rows[0]}


def read_evaluations(run_dir: str | pathlib.Path) -> list[dict]:
    """A run's `eval.jsonl`, one dict per evaluation."""
    path = pathlib.Path(run_dir) / "eval.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"run {run_dir}: no eval.jsonl")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over `window` values (shorter at the start), as long as `values`."""
    if window <= 0:
        raise ValueError(f"window: must be positive, got {window}")
    values = np.asarray(values, dtype=np.float64)
    sums = np.cumsum(np.concatenate([[0.0], values]))
    counts = np.minimum(np.arange(1, len(values) + 1), window)
    return (sums[1:] - sums[np.arange(1, len(values) + 1) - counts]) / counts
