"""The coarse-control environment on MJX: pure, jittable `reset` and `step`, and batches.

`PegTransferEnv` holds only static data (the compiled model, ids, the renderer's constants)
and exposes pure functions of a `State` pytree. A finished episode is reset on the next call
to `step` ("next-step" auto-reset): the call that ends an episode returns its true last
observation, so a learner can bootstrap through a truncation, and the following call starts a
fresh random episode (its own start state, its own frame stack) and ignores the action. The
reset's draw comes from the state's own key, never from a cached first state.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_peg import scene as scene_lib
from mjx_peg.config import EnvConfig
from mjx_peg.dimensions import scene_dimensions
from mjx_peg.renderer import Renderer, geom_poses
from mjx_peg.task import NUM_ACTIONS, action_table, grasp_errors, grasp_offset, paper_reward

_MM = 1e-3


@struct.dataclass
class State:
    """One environment's state. Batched states carry a leading env axis on every field."""

    data: mjx.Data
    """Physics state."""
    obs: jax.Array
    """(image_size, image_size, frame_stack) uint8, the newest frame last."""
    setpoint: jax.Array
    """(3,) commanded tool tip x (m), y (m) and roll (rad)."""
    distance_mm: jax.Array
    """d: horizontal distance from the tool tip to the grasp point, mm."""
    angle_error_deg: jax.Array
    """Angle between the jaws' opening axis and the grasped wall's normal, degrees in [0, 90]."""
    grasp_side: jax.Array
    """Index of the ring wall whose midpoint is closest to the tip (the one d and the angle use)."""
    reward: jax.Array
    """Reward of the step that led here (Eq. 1); 0 on an episode's first state."""
    terminated: jax.Array
    """The step that led here reached the goal."""
    truncated: jax.Array
    """The step that led here hit the step limit without reaching the goal."""
    step_count: jax.Array
    """Steps taken in this episode."""
    position: jax.Array
    """The target's start position, in the paper's numbering (1, 2, 3)."""
    rng: jax.Array
    """Key for the next episode's random start."""

    @property
    def done(self) -> jax.Array:
        """The episode has ended; the next `step` starts a new one."""
        return self.terminated | self.truncated


def _yaw_quat(yaw):
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)])


def check_actions(action) -> None:
    """Raises ValueError for action indices outside [0, 27); traced values pass unchecked."""
    if isinstance(action, jax.core.Tracer):
        return
    values = np.asarray(action)
    if not np.issubdtype(values.dtype, np.integer):
        raise ValueError(f"action: expected integer indices, got dtype {values.dtype}")
    if values.size and (values.min() < 0 or values.max() >= NUM_ACTIONS):
        bad = values[(values < 0) | (values >= NUM_ACTIONS)].ravel()[:5].tolist()
        raise ValueError(f"action: indices must be in [0, {NUM_ACTIONS}), got {bad}")


class PegTransferEnv:
    """The paper's coarse-control MDP on MJX.

    `reset(rng)` and `step(state, action)` are pure and jitted (one trace per env object),
    so they compose with `vmap`, `scan` and an outer `jit`. An out-of-range action index
    cannot raise in them; it is clipped into [0, 27). `checked_step` is the eager variant
    that raises ValueError for bad indices first.
    """

    def __init__(self, config: EnvConfig = EnvConfig()):
        self.config = config
        path = config.scene_file or scene_lib.asset_path(config.layout)
        self.mj_model = scene_lib.load_scene(path)
        dims = scene_dimensions(config.layout)
        self.layout = dims.layout
        if not config.contacts:
            # Coarse control never touches anything: no contacts, no gravity (so the free
            # ring stays put), no constraint solver (setpoints are clamped inside the joint
            # ranges). Also no collision pairs: MJX lacks the scene's cylinder-box pairs.
            for flag in ("mjDSBL_CONTACT", "mjDSBL_GRAVITY", "mjDSBL_CONSTRAINT"):
                self.mj_model.opt.disableflags |= int(getattr(mujoco.mjtDisableBit, flag))
            self.mj_model.geom_contype[:] = 0
            self.mj_model.geom_conaffinity[:] = 0
        device = jax.local_devices()[0]  # MJX would pick jax.devices()[0], which may be another process's
        try:
            self.mjx_model = mjx.put_model(self.mj_model, impl="jax", device=device)
        except NotImplementedError as error:
            if not config.contacts:
                raise
            raise ValueError(
                f"env.contacts: MJX cannot collide this scene's geoms ({error}); the MJX training env runs "
                "without contacts. MuJoCo (C) simulates them: mjx_peg.mujoco_env, the teleop runtime, "
                "python3 -m train.sim_to_sim"
            ) from None
        self.renderer = Renderer(self.mj_model, config.render)
        m = self.mj_model

        def qpos_of(joint: str) -> int:
            return int(m.joint(joint).qposadr[0])

        self._tool_qpos = np.array([qpos_of(j) for j in scene_lib.TOOL_JOINTS])
        self._jaw_qpos = np.array([qpos_of(j) for j in scene_lib.JAW_JOINTS])
        self._ring_qpos = qpos_of("ring_free")
        self._ring_body = m.body(scene_lib.RING_BODY).id
        self._tip_site = m.site(scene_lib.TIP_SITE).id
        self._actuator_order = np.array([m.actuator(a).id for a in scene_lib.ACTUATORS])
        # The ring's walls, read from the scene so a custom scene file stays consistent.
        walls = [g for g in range(m.ngeom) if m.geom_bodyid[g] == self._ring_body]
        self._side_midpoints_mm = (m.geom_pos[walls, :2] / _MM).astype(np.float32)
        wall_axes = np.stack([_quat_x_axis(m.geom_quat[g]) for g in walls])
        self._side_normals = (wall_axes[:, :2] / np.linalg.norm(wall_axes[:, :2], axis=-1, keepdims=True)).astype(
            np.float32
        )
        wall_height = 2.0 * m.geom_size[walls[0], 2]
        board_top = _board_top(m)
        self._ring_z = board_top + 0.5 * wall_height
        pegs = []
        for index in self.layout.positions:
            peg = m.geom(f"peg_{index}")
            pegs.append(peg.pos[:2].copy())
        self._position_xy = np.array(pegs, dtype=np.float32)
        self._start_positions = np.array(config.start_positions, dtype=np.int32)
        self._actions = action_table(config.dx_mm, config.dy_mm, config.droll_deg)
        self._action_steps = self._actions * np.array([_MM, _MM, np.pi / 180.0], dtype=np.float32)
        (x0, y0, x1, y1) = self.layout.workspace
        roll_lo, roll_hi = m.jnt_range[m.joint("roll").id]
        self._setpoint_low = np.array([x0 * _MM, y0 * _MM, roll_lo], dtype=np.float32)
        self._setpoint_high = np.array([x1 * _MM, y1 * _MM, roll_hi], dtype=np.float32)
        self._tip_height = self.layout.tip_height * _MM
        self._jaw_open = np.radians(dims.instrument.jaw_open_deg)
        self._base_data = mjx.make_data(self.mjx_model, impl="jax", device=device)
        self.observation_renderer = self.renderer
        if not config.contacts:
            # Nothing moves but the tool at its fixed height: each moving geom's silhouette
            # fits a window fitted over the workspace, and only those rays are cast.
            windows = self.renderer.fit_windows(*self._reachable_geom_poses())
            self.observation_renderer = self.renderer.with_windows(windows)
        self._bind_jitted()

    def _bind_jitted(self) -> None:
        # Tracing MJX takes seconds of Python. Jitted once per env object, one trace of a single
        # env's step and reset serves every program that vmaps them (the training epoch, the
        # evaluation, the benchmarks), whatever their batch sizes.
        self._jitted_step = jax.jit(self._unbatched_step)
        self._jitted_reset = jax.jit(self._unbatched_reset)

    def __copy__(self) -> PegTransferEnv:
        """A shallow copy whose jitted step and reset are its own: they see what the copy
        overrides (`render`, `observation_renderer`), not the original's."""
        clone = object.__new__(type(self))
        clone.__dict__.update(self.__dict__)
        clone._bind_jitted()
        return clone

    def _reachable_geom_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Geom poses over the coarse task's reachable set: tip on a grid over the workspace
        (1 mm beyond it) and across the roll range, the ring on each position at many yaws."""
        m = self.mj_model
        data = mujoco.MjData(m)
        (x0, y0, x1, y1) = self.layout.workspace
        roll_lo, roll_hi = m.jnt_range[m.joint("roll").id]
        xs, ys = np.linspace(x0 - 1, x1 + 1, 9) * _MM, np.linspace(y0 - 1, y1 + 1, 9) * _MM
        rolls = np.linspace(roll_lo, roll_hi, 13)
        tools = np.array(np.meshgrid(xs, ys, rolls, indexing="ij")).reshape(3, -1).T
        yaws = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)
        rings = np.array([(x, y, yaw) for x, y in self._position_xy for yaw in yaws])
        xpos, xmat = [], []
        for k in range(max(len(tools), len(rings))):
            (x, y, roll), (rx, ry, yaw) = tools[k % len(tools)], rings[k % len(rings)]
            data.qpos[:] = m.qpos0
            data.qpos[self._tool_qpos] = (x, y, self._tip_height, roll, 0.0, 0.0)
            data.qpos[self._jaw_qpos] = self._jaw_open
            yaw_quat = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
            data.qpos[self._ring_qpos : self._ring_qpos + 7] = (rx, ry, self._ring_z, *yaw_quat)
            mujoco.mj_kinematics(m, data)
            xpos.append(data.geom_xpos.copy())
            xmat.append(data.geom_xmat.reshape(-1, 3, 3).copy())
        return np.stack(xpos), np.stack(xmat)

    # ----------------------------------------------------------------------------------
    # Measurements shared with the CPU runtime: they read only arrays MjData also has.
    # ----------------------------------------------------------------------------------
    def measure(self, data) -> tuple[jax.Array, jax.Array]:
        """d (mm) and the angle error (degrees) of an mjx.Data or a mujoco.MjData."""
        d, angle, _ = self.measure_grasp(data)
        return d, angle

    def measure_grasp(self, data) -> tuple[jax.Array, jax.Array, jax.Array]:
        """d (mm), the angle error (degrees) and the index of the wall they refer to."""
        return grasp_errors(*self._grasp_inputs(data))

    def grasp_offset(self, data) -> tuple[jax.Array, jax.Array]:
        """Tip minus grasp point (mm, (2,)) and the signed angle error (degrees, in [-90, 90))
        of one mjx.Data or MjData (`mjx_peg.task.grasp_offset`)."""
        offset, signed, _ = grasp_offset(*self._grasp_inputs(data))
        return offset, signed

    def _grasp_inputs(self, data):
        site_xpos = jnp.asarray(data.site_xpos)[self._tip_site]
        site_xmat = jnp.asarray(data.site_xmat).reshape(-1, 3, 3)[self._tip_site]
        ring_xpos = jnp.asarray(data.xpos)[self._ring_body]
        ring_xmat = jnp.asarray(data.xmat).reshape(-1, 3, 3)[self._ring_body]
        return (
            site_xpos[:2] / _MM,
            site_xmat[:2, 0],
            ring_xpos[:2] / _MM,
            ring_xmat[:2, :2],
            jnp.asarray(self._side_midpoints_mm),
            jnp.asarray(self._side_normals),
        )

    def ring_pose(self, data) -> tuple[jax.Array, jax.Array]:
        """The ring's centre (x, y) in metres and its yaw in radians, of an mjx.Data or MjData
        (leading batch axes kept)."""
        xpos = jnp.asarray(data.xpos)[..., self._ring_body, :]
        xmat = jnp.asarray(data.xmat).reshape(*jnp.shape(data.xpos)[:-2], -1, 3, 3)[..., self._ring_body, :, :]
        return xpos[..., :2], jnp.arctan2(xmat[..., 1, 0], xmat[..., 0, 0])

    def render(self, data) -> jax.Array:
        """The observation frame of a state of this env (mjx.Data or MjData), (size, size) uint8.

        Drawn by `observation_renderer`, which is valid for the poses this env's dynamics reach;
        `renderer` draws any pose.
        """
        return self.observation_renderer.frame(*geom_poses(data))

    @property
    def num_actions(self) -> int:
        return NUM_ACTIONS

    @property
    def observation_shape(self) -> tuple[int, int, int]:
        """(image_size, image_size, frame_stack) of the uint8 observations `State.obs`."""
        render = self.config.render
        return (render.image_size, render.image_size, render.frame_stack)

    @property
    def actions(self) -> np.ndarray:
        """The (27, 3) action table `[dx_mm, dy_mm, droll_deg]` of this env's config."""
        return self._actions.copy()

    # ----------------------------------------------------------------------------------
    # Pure functions
    # ----------------------------------------------------------------------------------
    def ctrl_for(self, setpoint, jaw):
        """Actuator targets for a tip setpoint (x, y, roll) at the fixed height."""
        targets = jnp.stack([setpoint[0], setpoint[1], jnp.asarray(self._tip_height), setpoint[2], 0.0, 0.0, jaw, jaw])
        return jnp.zeros(self.mj_model.nu).at[self._actuator_order].set(targets)

    def sample_start(self, rng):
        """A random start: (qpos, setpoint, position) with the target on a start position."""
        k_pos, k_yaw, k_tip, k_roll = jax.random.split(rng, 4)
        position = jax.random.choice(k_pos, jnp.asarray(self._start_positions))
        ring_xy = jnp.asarray(self._position_xy)[position - 1]
        yaw = jax.random.uniform(k_yaw, (), minval=0.0, maxval=2.0 * jnp.pi)
        x0, y0, x1, y1 = self.layout.region_a
        tip_xy = jax.random.uniform(k_tip, (2,), minval=jnp.array([x0, y0]) * _MM, maxval=jnp.array([x1, y1]) * _MM)
        roll = jax.random.uniform(k_roll, (), minval=-jnp.pi / 2, maxval=jnp.pi / 2)
        qpos = jnp.asarray(self.mj_model.qpos0, dtype=jnp.float32)
        ring = jnp.concatenate([jnp.array([ring_xy[0], ring_xy[1], self._ring_z]), _yaw_quat(yaw)])
        qpos = qpos.at[self._ring_qpos : self._ring_qpos + 7].set(ring)
        tool = jnp.stack([tip_xy[0], tip_xy[1], jnp.asarray(self._tip_height), roll, 0.0, 0.0])
        qpos = qpos.at[self._tool_qpos].set(tool)
        qpos = qpos.at[self._jaw_qpos].set(self._jaw_open)
        return qpos, jnp.stack([tip_xy[0], tip_xy[1], roll]), position.astype(jnp.int32)

    def _fresh(self, rng):
        """Physics and metrics of a new episode, before rendering."""
        qpos, setpoint, position = self.sample_start(rng)
        data = self._base_data.replace(qpos=qpos, ctrl=self.ctrl_for(setpoint, self._jaw_open))
        # Poses only: `mjx.step` runs the whole forward pass from qpos and qvel (zero here)
        # before it integrates, so the rest of `forward` would change nothing that follows.
        data = mjx.kinematics(self.mjx_model, data)
        return data, setpoint, position

    def reset(self, rng: jax.Array) -> State:
        """Starts an episode: random target position and yaw, random tip in region A (pure)."""
        return self._jitted_reset(rng)

    def _unbatched_reset(self, rng: jax.Array) -> State:
        rng, start = jax.random.split(rng)
        data, setpoint, position = self._fresh(start)
        d, angle, side = self.measure_grasp(data)
        frame = self.render(data)
        false = jnp.zeros((), bool)
        return State(
            data=data,
            obs=jnp.repeat(frame[..., None], self.config.render.frame_stack, axis=-1),
            setpoint=setpoint,
            distance_mm=d,
            angle_error_deg=angle,
            grasp_side=side.astype(jnp.int32),
            reward=jnp.zeros(()),
            terminated=false,
            truncated=false,
            step_count=jnp.zeros((), jnp.int32),
            position=position,
            rng=rng,
        )

    def next_setpoint(self, setpoint, action):
        """The setpoint (x, y, roll) after one action index, clamped to the workspace and roll range."""
        step = jnp.asarray(self._action_steps)[jnp.clip(action, 0, NUM_ACTIONS - 1)]
        return jnp.clip(setpoint + step, self._setpoint_low, self._setpoint_high)

    def _advance(self, state: State, action):
        """Applies one action: new setpoint, then physics substeps (servo) or poses (kinematic)."""
        setpoint = self.next_setpoint(state.setpoint, action)
        data = state.data.replace(ctrl=self.ctrl_for(setpoint, self._jaw_open))
        if self.config.instrument == "kinematic":
            tool = jnp.stack([setpoint[0], setpoint[1], jnp.asarray(self._tip_height), setpoint[2], 0.0, 0.0])
            data = data.replace(qpos=data.qpos.at[self._tool_qpos].set(tool))
            return mjx.kinematics(self.mjx_model, data), setpoint

        def substep(data, _):
            return mjx.step(self.mjx_model, data), None

        data, _ = jax.lax.scan(substep, data, None, length=self.config.substeps)
        return data, setpoint

    def step(self, state: State, action) -> State:
        """One action (an index into the action table); resets a finished episode instead (pure)."""
        return self._jitted_step(state, action)

    def _unbatched_step(self, state: State, action) -> State:
        cfg = self.config
        stepped_data, stepped_setpoint = self._advance(state, action)
        rng, start = jax.random.split(state.rng)
        fresh_data, fresh_setpoint, fresh_position = self._fresh(start)
        reset = state.done

        def pick(fresh, stepped):
            return jnp.where(reset, fresh, stepped)

        data = jax.tree.map(pick, fresh_data, stepped_data)
        setpoint = pick(fresh_setpoint, stepped_setpoint)
        d, angle, side = self.measure_grasp(data)
        reward = paper_reward(state.distance_mm, d, state.angle_error_deg, angle, cfg.d_threshold_mm)
        step_count = jnp.where(reset, 0, state.step_count + 1)
        success = (d <= cfg.success_distance_mm) & (angle <= cfg.success_angle_deg)
        terminated = ~reset & success
        truncated = ~reset & ~success & (step_count >= cfg.max_steps)
        frame = self.render(data)
        pushed = jnp.concatenate([state.obs[..., 1:], frame[..., None]], axis=-1)
        fresh_obs = jnp.repeat(frame[..., None], cfg.render.frame_stack, axis=-1)
        return State(
            data=data,
            obs=jnp.where(reset, fresh_obs, pushed),
            setpoint=setpoint,
            distance_mm=d,
            angle_error_deg=angle,
            grasp_side=side.astype(jnp.int32),
            reward=jnp.where(reset, 0.0, reward),
            terminated=terminated,
            truncated=truncated,
            step_count=step_count,
            position=jnp.where(reset, fresh_position, state.position),
            rng=jnp.where(reset, rng, state.rng),
        )

    def checked_step(self, state: State, action) -> State:
        """`step` for concrete inputs: raises ValueError for indices outside [0, 27) first."""
        check_actions(action)
        return self.step(state, jnp.asarray(action, jnp.int32))

    # ----------------------------------------------------------------------------------
    # Batches
    # ----------------------------------------------------------------------------------
    def batch_reset(self, rng: jax.Array, num_envs: int) -> State:
        """Resets `num_envs` independent environments; fields gain a leading env axis."""
        return jax.vmap(self.reset)(jax.random.split(rng, num_envs))

    def batch_step(self, states: State, actions) -> State:
        """Steps a batch of environments with one action index each (pure, like `step`)."""
        return jax.vmap(self.step)(states, actions)

    def checked_batch_step(self, states: State, actions) -> State:
        """`batch_step` for concrete inputs: raises ValueError for bad indices first."""
        check_actions(actions)
        return self.batch_step(states, jnp.asarray(actions, jnp.int32))


def _quat_x_axis(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=np.float64))
    return mat.reshape(3, 3)[:, 0]


def _board_top(model: mujoco.MjModel) -> float:
    board = model.geom("board")
    return float(board.pos[2] + board.size[2])


def make_env(config: EnvConfig = EnvConfig()) -> PegTransferEnv:
    """Builds the coarse-control environment from its config."""
    return PegTransferEnv(config)
