"""The coarse-control MDP on MuJoCo (C): the same task as `PegTransferEnv`, stepped on the CPU.

`MujocoPegTransferEnv` is the CPU twin of the MJX environment: the same scene file, the same
action table, setpoint clamping and substeps, the same start distribution, the same d, angle
error and grasp side (`mjx_peg.task.grasp_errors`), the same renderer (`mjx_peg.renderer`,
jitted, called on the `MjData`'s geom poses), the same frame stack, reward (Eq. 1),
termination and truncation. It shares rather than copies: the MDP's pure functions are the
same `mjx_peg.task.PegTask` the MJX env steps (`sample_start`, `next_setpoint`, `ctrl_for`,
`measure`, `reward`, `success`, `push_frame`), compiled with `jax.jit` where they take JAX
arrays, and it renders with a `PegTransferEnv` of the same config; only the physics is
`mujoco.mj_step`. The compiled helpers are cached per task, so many instances (a vector of
Gymnasium envs) compile them once.

Unlike the MJX env it has Gymnasium's episode semantics: `reset` starts an episode, `step`
returns `(obs, reward, terminated, truncated, info)`, and a finished episode must be reset
explicitly. Starts follow the MJX env's keys: `reset(seed=s)` starts where
`PegTransferEnv.reset(jax.random.key(s))` does, and each later `reset()` where the MJX env's
next auto-reset would, so one seed gives the same sequence of episodes on both sides.

    env = MujocoPegTransferEnv(EnvConfig())           # contacts as in the config (off)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(13)
    results = env.run_policy(policy.act, episodes=100, seed=0)   # greedy success on C MuJoCo
"""

from __future__ import annotations

import dataclasses
import functools
import types
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_peg import scene as scene_lib
from mjx_peg.config import EnvConfig
from mjx_peg.env import PegTransferEnv, State, check_actions

# Fields of EnvConfig that only the episode logic reads (done here, in numpy), never the
# static task data or the compiled helpers: configs that differ only in them share one compile.
_EPISODE_FIELDS = ("contacts", "max_steps", "substeps", "d_threshold_mm", "success_distance_mm", "success_angle_deg")


@dataclasses.dataclass(frozen=True)
class Start:
    """An episode's start: what `PegTransferEnv.sample_start` draws."""

    qpos: np.ndarray
    """(nq,) joint positions: the ring on its position with its yaw, the tool in region A."""
    setpoint: np.ndarray
    """(3,) float32 commanded tip x (m), y (m) and roll (rad)."""
    position: int
    """The target's position, in the paper's numbering (1, 2, 3)."""


@dataclasses.dataclass(frozen=True)
class EpisodeResults:
    """Per-episode outcomes of `run_policy`; each field has one entry per episode."""

    success: np.ndarray
    """bool: the episode terminated (reached the goal) before the step limit."""
    length: np.ndarray
    """int: steps taken."""
    episode_return: np.ndarray
    """float: sum of the episode's Eq. 1 rewards."""
    final_distance_mm: np.ndarray
    """float: d at the episode's last step."""
    final_angle_deg: np.ndarray
    """float: the angle error at the episode's last step."""
    position: np.ndarray
    """int: the target's start position (1, 2, 3)."""

    @property
    def success_rate(self) -> float:
        """Fraction of episodes that succeeded."""
        return float(np.mean(self.success))

    def summary(self) -> dict:
        """Means over the episodes, with the success rate per start position."""
        per_position = {
            int(p): float(np.mean(self.success[self.position == p])) for p in np.unique(self.position).tolist()
        }
        return {
            "episodes": int(self.success.size),
            "success_rate": self.success_rate,
            "mean_length": float(np.mean(self.length)),
            "mean_return": float(np.mean(self.episode_return)),
            "final_distance_mm": float(np.mean(self.final_distance_mm)),
            "final_angle_deg": float(np.mean(self.final_angle_deg)),
            "per_position": per_position,
        }


class _Task(types.SimpleNamespace):
    """A `PegTransferEnv` for the static data, and its helpers compiled for the CPU runtime."""


@functools.lru_cache(maxsize=8)
def _compiled_task(static_config: EnvConfig) -> _Task:
    env = PegTransferEnv(static_config)
    task = env.task

    def start(rng):
        # As PegTransferEnv.reset and its auto-reset do: split, draw from the second key.
        rng, key = jax.random.split(rng)
        qpos, setpoint, position = task.sample_start(key)
        return rng, qpos, setpoint, position, task.ctrl_for(setpoint)

    def command(setpoint, action):
        setpoint = task.next_setpoint(setpoint, action)
        return setpoint, task.ctrl_for(setpoint)

    def observe(geom_xpos, geom_xmat, site_xpos, site_xmat, xpos, xmat):
        data = types.SimpleNamespace(
            geom_xpos=geom_xpos, geom_xmat=geom_xmat, site_xpos=site_xpos, site_xmat=site_xmat, xpos=xpos, xmat=xmat
        )
        d, angle, side = task.measure(*task.poses(data))
        return env.render(data), d, angle, side

    def full_frame(geom_xpos, geom_xmat):
        return env.renderer.full_frame(geom_xpos, jnp.reshape(geom_xmat, (-1, 3, 3)))

    return _Task(
        env=env,
        start=jax.jit(start),
        ctrl=jax.jit(task.ctrl_for),
        command=jax.jit(command),
        observe=jax.jit(observe),
        full_frame=jax.jit(full_frame),
    )


def _static_config(config: EnvConfig) -> EnvConfig:
    defaults = EnvConfig()
    return dataclasses.replace(config, **{name: getattr(defaults, name) for name in _EPISODE_FIELDS})


class MujocoPegTransferEnv:
    """The paper's coarse-control MDP on MuJoCo (C) physics; see the module docstring.

    Args:
        config: the MDP, as for `PegTransferEnv`.
        contacts: simulate the full scene (contacts, gravity, constraints) instead of the
            training model without them; by default `config.contacts`.

    Attributes:
        model, data: the `mujoco.MjModel` stepped and its `mujoco.MjData`.
        mjx_env: the `PegTransferEnv` whose static data and helpers this env uses.
    """

    def __init__(self, config: EnvConfig = EnvConfig(), contacts: bool | None = None):
        if not isinstance(config, EnvConfig):
            raise ValueError(f"config: must be an EnvConfig, got {type(config).__name__}")
        if contacts is not None and not isinstance(contacts, bool):
            raise ValueError(f"contacts: must be True, False or None, got {contacts!r}")
        self.contacts = config.contacts if contacts is None else contacts
        # The frames come from the renderer's JAX ops on the CPU: a policy trained with the
        # Pallas kernel (the same pixels, for the MJX env's patches) plays here as well.
        config = dataclasses.replace(config, render=dataclasses.replace(config.render, kernel="xla"))
        # MuJoCo (C) always moves the instrument with its servos, whatever the training model.
        self.config = dataclasses.replace(config, contacts=self.contacts, instrument="servo")
        self._task = _compiled_task(_static_config(config))
        self.mjx_env = self._task.env
        self.task = dataclasses.replace(self.mjx_env.task, config=self.config)
        """The MDP's pure functions (`mjx_peg.task.PegTask`), with this env's episode settings."""
        if self.contacts:
            # The full scene, as the file has it (MJX cannot compile its collisions; C can).
            self.model = scene_lib.load_scene(config.scene_file or scene_lib.asset_path(config.layout))
        else:
            self.model = self.mjx_env.mj_model  # contacts, gravity and constraints disabled
        self.data = mujoco.MjData(self.model)
        self._tip_site = self.model.site(scene_lib.TIP_SITE).id
        self._rng: jax.Array | None = None
        self._setpoint = np.zeros(3, np.float32)
        self._obs: np.ndarray | None = None
        self._distance = self._angle = np.float32(0.0)
        self._side = 0
        self._position = 0
        self._step_count = 0
        self._done = True

    # ----------------------------------------------------------------------------------
    # Properties
    # ----------------------------------------------------------------------------------
    @property
    def num_actions(self) -> int:
        """Size of the discrete action set (27)."""
        return self.task.num_actions

    @property
    def observation_shape(self) -> tuple[int, int, int]:
        """(image_size, image_size, frame_stack) of the uint8 observations."""
        return self.config.observation_shape

    @property
    def control_dt(self) -> float:
        """Simulated seconds per action (substeps x timestep)."""
        return self.config.substeps * float(self.model.opt.timestep)

    @property
    def setpoint(self) -> np.ndarray:
        """The commanded tip x (m), y (m) and roll (rad)."""
        return self._setpoint.copy()

    @property
    def tip_position(self) -> np.ndarray:
        """The tool tip's world position (m), as the last step's kinematics put it."""
        return self.data.site_xpos[self._tip_site].copy()

    @property
    def done(self) -> bool:
        """The episode has ended (or none has started): `reset` before the next `step`."""
        return self._done

    @property
    def info(self) -> dict:
        """The current state's measurements, as `reset` and `step` return them."""
        return {
            "distance_mm": float(self._distance),
            "angle_error_deg": float(self._angle),
            "grasp_side": int(self._side),
            "position": int(self._position),
            "step_count": int(self._step_count),
        }

    # ----------------------------------------------------------------------------------
    # Episodes
    # ----------------------------------------------------------------------------------
    def sample_start(self, seed: int | jax.Array) -> Start:
        """The start that `reset(seed=seed)` (an int) or a start drawn from a key would use."""
        rng = jax.random.key(seed) if isinstance(seed, int) else seed
        _, qpos, setpoint, position, _ = self._task.start(rng)
        return Start(np.asarray(qpos), np.asarray(setpoint, np.float32), int(position))

    def reset(self, seed: int | None = None, start: Start | None = None) -> tuple[np.ndarray, dict]:
        """Starts an episode and returns its first observation and info.

        Args:
            seed: reseed the start draws (`PegTransferEnv.reset(jax.random.key(seed))`'s start).
                Without it, the next start of the current key sequence (the MJX env's next
                auto-reset); a sequence never seeded starts from seed 0.
            start: start exactly here instead (e.g. `sample_start(...)` or a copied state);
                the key sequence is left as it is.
        """
        if seed is not None:
            if not isinstance(seed, int | np.integer) or isinstance(seed, bool):
                raise ValueError(f"seed: must be an int, got {seed!r}")
            self._rng = jax.random.key(int(seed))
        if self._rng is None:
            self._rng = jax.random.key(0)
        if start is None:
            self._rng, qpos, setpoint, position, _ = self._task.start(self._rng)
            start = Start(np.asarray(qpos), np.asarray(setpoint, np.float32), int(position))
        elif not isinstance(start, Start):
            raise ValueError(f"start: must be a Start, got {type(start).__name__}")
        if start.qpos.shape != (self.model.nq,):
            raise ValueError(f"start: qpos has shape {start.qpos.shape}, the scene has nq = {self.model.nq}")
        ctrl = self._task.ctrl(jnp.asarray(start.setpoint, jnp.float32))
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = start.qpos
        self.data.ctrl[:] = np.asarray(ctrl)
        mujoco.mj_forward(self.model, self.data)
        self._setpoint = np.asarray(start.setpoint, np.float32).copy()
        self._position = int(start.position)
        self._step_count = 0
        self._done = False
        frame = self._measure()
        self._obs = self.task.first_stack(frame)
        return self._obs.copy(), self.info

    def set_state_from(self, state: State) -> tuple[np.ndarray, dict]:
        """Continues from one (unbatched) MJX `State`: its physics, setpoint, frames and metrics.

        The next `step` then matches `PegTransferEnv.step(state, action)`, and later `reset()`s
        follow the state's key. A finished state is copied as it is (reset before stepping).
        Returns the state's observation and info.
        """
        if np.ndim(state.step_count) != 0:
            raise ValueError("state: expected one environment's State, got a batch")
        mujoco.mj_resetData(self.model, self.data)
        if state.data is None:  # the kinematic instrument: at rest at its setpoint
            self.data.qpos[:] = np.asarray(state.qpos)
            self.data.ctrl[:] = np.asarray(self._task.ctrl(jnp.asarray(state.setpoint, jnp.float32)))
        else:
            for name in ("qpos", "qvel", "act", "ctrl", "qacc_warmstart"):
                getattr(self.data, name)[:] = np.asarray(getattr(state.data, name))
        mujoco.mj_forward(self.model, self.data)
        self._setpoint = np.asarray(state.setpoint, np.float32).copy()
        self._obs = np.asarray(state.obs).copy()
        self._distance = np.float32(state.distance_mm)
        self._angle = np.float32(state.angle_error_deg)
        self._side = int(state.grasp_side)
        self._position = int(state.position)
        self._step_count = int(state.step_count)
        self._done = bool(state.terminated) or bool(state.truncated)
        key = state.rng
        self._rng = key if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key) else jax.random.wrap_key_data(key)
        return self._obs.copy(), self.info

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Applies one action index (0-26) for `substeps` physics steps.

        Returns:
            (obs, reward, terminated, truncated, info): the new frame stack; Eq. 1's reward;
            the goal was reached; the step limit was hit without it; d, the angle error, the
            grasp side, the start position, the step count and `is_success`.

        Raises:
            ValueError: the action is not one integer index in [0, 27).
            RuntimeError: no episode is running (call `reset`).
        """
        if np.size(action) != 1:
            raise ValueError(f"action: expected one index, got shape {np.shape(action)}")
        check_actions(action)
        if self._done:
            raise RuntimeError("step: no episode is running; call reset() first (episodes end at termination)")
        cfg = self.config
        setpoint, ctrl = self._task.command(jnp.asarray(self._setpoint), jnp.int32(np.asarray(action).item()))
        self._setpoint = np.asarray(setpoint, np.float32)
        self.data.ctrl[:] = np.asarray(ctrl)
        mujoco.mj_step(self.model, self.data, nstep=cfg.substeps)
        d_before, angle_before = self._distance, self._angle
        frame = self._measure()
        reward = float(self.task.reward(d_before, self._distance, angle_before, self._angle))
        self._step_count += 1
        terminated = bool(self.task.success(self._distance, self._angle))
        truncated = not terminated and self._step_count >= cfg.max_steps
        self._done = terminated or truncated
        self._obs = self.task.push_frame(self._obs, frame, False)
        return self._obs.copy(), reward, terminated, truncated, {**self.info, "is_success": terminated}

    def _measure(self) -> np.ndarray:
        """Renders the data and updates d, the angle error and the side; returns the frame."""
        data = self.data
        frame, d, angle, side = self._task.observe(
            data.geom_xpos, data.geom_xmat, data.site_xpos, data.site_xmat, data.xpos, data.xmat
        )
        self._distance, self._angle, self._side = np.float32(d), np.float32(angle), int(side)
        return np.asarray(frame)

    def render_full_frame(self) -> np.ndarray:
        """The whole endoscope frame of the current state, (frame_height, frame_width) uint8."""
        return np.asarray(self._task.full_frame(self.data.geom_xpos, self.data.geom_xmat))

    # ----------------------------------------------------------------------------------
    # Evaluation
    # ----------------------------------------------------------------------------------
    def run_policy(self, policy_fn: Callable, episodes: int, seed: int = 0) -> EpisodeResults:
        """Runs a policy for whole episodes and returns each one's outcome.

        Episode 1 starts from `reset(seed=seed)`, the later ones from `reset()`, so the starts
        are those of one MJX env seeded with `jax.random.key(seed)` and auto-reset.

        Args:
            policy_fn: `obs -> action`, on one (image_size, image_size, frame_stack) uint8
                observation; the action is an index (an int or a one-element array), e.g.
                `train.checkpoint.load_policy(path).act` (wrap it in `jax.jit` for speed).
            episodes: number of episodes, at least 1.
            seed: seed of the first start.
        """
        if not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes: must be a positive int, got {episodes!r}")
        columns = {field.name: [] for field in dataclasses.fields(EpisodeResults)}
        for episode in range(episodes):
            obs, info = self.reset(seed=seed if episode == 0 else None)
            total, terminated, truncated = 0.0, False, False
            while not (terminated or truncated):
                action = np.asarray(policy_fn(obs))
                obs, reward, terminated, truncated, info = self.step(action.reshape(-1)[0] if action.ndim else action)
                total += reward
            columns["success"].append(terminated)
            columns["length"].append(info["step_count"])
            columns["episode_return"].append(total)
            columns["final_distance_mm"].append(info["distance_mm"])
            columns["final_angle_deg"].append(info["angle_error_deg"])
            columns["position"].append(info["position"])
        dtypes = {"success": bool, "length": np.int32, "position": np.int32}
        return EpisodeResults(**{k: np.asarray(v, dtypes.get(k, np.float64)) for k, v in columns.items()})


def run_policy(
    policy_fn: Callable, episodes: int, seed: int = 0, config: EnvConfig = EnvConfig(), contacts: bool | None = None
) -> EpisodeResults:
    """Evaluates `policy_fn` on MuJoCo (C) physics; see `MujocoPegTransferEnv.run_policy`.

    For a checkpoint: `run_policy(jax.jit(policy.act), 100, config=policy.env_config)`.
    """
    return MujocoPegTransferEnv(config, contacts=contacts).run_policy(policy_fn, episodes, seed)
