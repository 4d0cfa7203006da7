"""Shared fixtures: one environment and its compiled functions for the whole test session."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # MuJoCo's reference renderer, headless

import jax
import pytest

from mjx_peg import EnvConfig, make_env


@pytest.fixture(scope="session")
def env():
    """The default environment."""
    return make_env(EnvConfig())


@pytest.fixture(scope="session")
def jit_reset(env):
    return jax.jit(env.reset)


@pytest.fixture(scope="session")
def jit_step(env):
    return jax.jit(env._step)
