"""mjx-peg: the peg-transfer task of Zhu, Zhang and Lo on MJX, with a pure-JAX renderer."""

import contextlib
import io

from mjx_peg.gl_backend import apply_default_backend
from mjx_peg.xla_flags import apply_default_flags

apply_default_flags()  # before JAX starts a backend: XLA reads its flags then
apply_default_backend()  # before mujoco is imported: it reads MUJOCO_GL then

# mujoco.mjx prints a line on import when its optional Warp backend is absent; we use the JAX one.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx  # noqa: F401

from mjx_peg.config import EnvConfig, RenderConfig
from mjx_peg.env import PegTransferEnv, State, make_env
from mjx_peg.renderer import Renderer
from mjx_peg.scene import SceneFileError, load_scene
from mjx_peg.task import NUM_ACTIONS, action_table, paper_reward

__all__ = [
    "NUM_ACTIONS",
    "EnvConfig",
    "PegTransferEnv",
    "RenderConfig",
    "Renderer",
    "SceneFileError",
    "State",
    "action_table",
    "load_scene",
    "make_env",
    "paper_reward",
]
