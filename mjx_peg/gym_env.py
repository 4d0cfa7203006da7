"""A Gymnasium environment for the task on MuJoCo (C): `gymnasium.make("MjxPeg-v0")`.

    import gymnasium
    import mjx_peg.gym_env  # registers MjxPeg-v0 (or: gymnasium.make("mjx_peg.gym_env:MjxPeg-v0"))

    env = gymnasium.make("MjxPeg-v0")                      # EnvConfig() defaults
    env = gymnasium.make("MjxPeg-v0", config=EnvConfig(max_steps=50), contacts=True)
    obs, info = env.reset(seed=0)                          # (64, 64, 4) uint8, newest frame last
    obs, reward, terminated, truncated, info = env.step(13)

`PegTransferGymEnv` wraps `mjx_peg.mujoco_env.MujocoPegTransferEnv`, so it is the same MDP as
the MJX training env (scene, actions, renderer, frame stack, Eq. 1 reward, termination at the
goal and truncation at `max_steps`), with Gymnasium's conventions: `terminated` and `truncated`
apart, no auto-reset inside (vector envs and wrappers do it), `reset(seed=...)` reseeds. The
observation space is `Box(0, 255, (image_size, image_size, frame_stack), uint8)`, channels last
(Stable-Baselines3 transposes such image spaces itself, with `VecTransposeImage`), and the
action space `Discrete(27)`, the indices of `mjx_peg.task.action_table`.

Gymnasium and this module's other needs come with the `gym` extra (`pip install mjx-peg[gym]`);
`import mjx_peg` never imports this module.
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from mjx_peg.config import EnvConfig
from mjx_peg.mujoco_env import MujocoPegTransferEnv, Start

ENV_ID = "MjxPeg-v0"
"""The id this module registers with Gymnasium."""
ENTRY_POINT = "mjx_peg.gym_env:PegTransferGymEnv"


class PegTransferGymEnv(gymnasium.Env):
    """The coarse-control MDP on MuJoCo (C) as a `gymnasium.Env`; see the module docstring.

    Args:
        config: the MDP (`EnvConfig()` by default).
        contacts: simulate the full scene (contacts, gravity, constraints); by default
            `config.contacts` (off: the training model).
        render_mode: None, or "rgb_array": `render()` returns the whole endoscope frame,
            (frame_height, frame_width, 3) uint8 (gray, as the renderer sees the scene).

    `info` carries `distance_mm` (d), `angle_error_deg`, `grasp_side`, `position` (the target's
    start position, 1-3) and `step_count`; `step`'s info also `is_success`.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, config: EnvConfig | None = None, contacts: bool | None = None, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: {render_mode!r} is not supported; use None or 'rgb_array'")
        self.env = MujocoPegTransferEnv(EnvConfig() if config is None else config, contacts=contacts)
        self.config = self.env.config
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.env.control_dt)}
        self.observation_space = spaces.Box(0, 255, self.env.observation_shape, np.uint8)
        self.action_space = spaces.Discrete(self.env.num_actions)
        self._seeded = False

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Starts an episode.

        Args:
            seed: reseeds the start draws (the start of the MJX env reset with
                `jax.random.key(seed)`); without it, the next start of the current sequence,
                which an unseeded env begins from a seed of `self.np_random`.
            options: {"start": mjx_peg.mujoco_env.Start} starts exactly there.
        """
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"start"}
        if unknown:
            raise ValueError(f"options: unknown keys {sorted(unknown)}; the only option is 'start'")
        start = options.get("start")
        if start is not None and not isinstance(start, Start):
            raise ValueError(f"options: 'start' must be a mjx_peg.mujoco_env.Start, got {type(start).__name__}")
        if seed is None and not self._seeded:
            seed = int(self.np_random.integers(2**31))
        self._seeded = True
        return self.env.reset(seed=seed, start=start)

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict]:
        """One action index in [0, 27); see `MujocoPegTransferEnv.step`."""
        return self.env.step(action)

    def render(self) -> np.ndarray | None:
        """The whole camera frame as RGB (render_mode "rgb_array"), else None."""
        if self.render_mode != "rgb_array":
            return None
        return np.repeat(self.env.render_full_frame()[..., None], 3, axis=-1)


def register() -> None:
    """Registers `MjxPeg-v0` with Gymnasium (once; called on import of this module)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ENTRY_POINT)


register()
