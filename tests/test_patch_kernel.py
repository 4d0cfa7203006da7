"""The Pallas patch kernel draws the pure-JAX renderer's frames, and lowers through Triton.

On this CPU the kernel runs in Pallas's interpreter, which evaluates the kernel's own code
(its loops, gathers, masks and rounding) as XLA ops: the frames must equal the reference's
pixel for pixel. The GPU build is checked by lowering the kernel for CUDA (Triton IR, which
fails on an operation Triton lacks); on a GPU, `mjx-peg bench env` reports its parity.
"""

import dataclasses

import jax
import numpy as np
import pytest
from poses import coarse_task_poses, over_ring_poses

from mjx_peg import EnvConfig, RenderConfig, make_env
from mjx_peg.patch_kernel import PatchKernel, _round_half_even


@pytest.fixture(scope="module")
def kernel_and_reference(env):
    """`(xpos, xmat) -> (kernel frames, pure-JAX frames in patches, patch starts)`, vmapped."""
    reference = env.observation_renderer
    kernel = PatchKernel(reference, interpret=True)

    def frames(xpos, xmat):
        return kernel.frame(xpos, xmat), reference.frame(xpos, xmat), reference.patch_starts(xpos, xmat)[0]

    return jax.jit(jax.vmap(frames))


def test_kernel_frames_equal_the_reference(env, kernel_and_reference):
    xpos, xmat = coarse_task_poses(env, np.random.default_rng(5), 24)
    kernel, reference, _ = (np.asarray(x) for x in kernel_and_reference(xpos, xmat))
    assert kernel.dtype == np.uint8 and kernel.shape == reference.shape
    np.testing.assert_array_equal(kernel, reference)
    static = env.observation_renderer.static_frame
    assert (reference != static).any(axis=(1, 2)).all()  # every frame shows a moving geom


def test_kernel_composites_overlapping_patches(env, kernel_and_reference):
    """The tool over the ring: the kernel tests the other tree's geoms where the patches overlap."""
    xpos, xmat = over_ring_poses(env, np.random.default_rng(8), 24)
    kernel, reference, starts = (np.asarray(x) for x in kernel_and_reference(xpos, xmat))
    sizes = np.array([(p.rows, p.cols) for p in env.observation_renderer.patches])
    overlap = np.all((starts[:, 0] < starts[:, 1] + sizes[1]) & (starts[:, 1] < starts[:, 0] + sizes[0]), axis=-1)
    assert overlap.mean() > 0.9
    np.testing.assert_array_equal(kernel, reference)


def test_kernel_lowers_through_triton_for_cuda(env):
    kernel = PatchKernel(env.observation_renderer, interpret=False)
    xpos, xmat = coarse_task_poses(env, np.random.default_rng(0), 2)
    lowered = jax.jit(jax.vmap(kernel.frame)).trace(xpos, xmat).lower(lowering_platforms=("cuda",))
    text = lowered.as_text()
    assert "xla.gpu.triton" in text and "patched_frame" in text


def test_round_half_even_is_jnp_round():
    x = np.array([0.0, 0.5, 1.5, 2.5, 2.4999, 2.5001, 127.5, 128.5, 254.5, 255.0], np.float32)
    np.testing.assert_array_equal(np.asarray(_round_half_even(x)), np.round(x))


def test_kernel_refuses_a_renderer_without_patches_and_odd_warps(env):
    with pytest.raises(ValueError, match="patches"):
        PatchKernel(env.renderer)
    with pytest.raises(ValueError, match="num_warps"):
        PatchKernel(env.observation_renderer, num_warps=3)


def test_the_env_draws_with_the_kernel_when_configured(env):
    config = dataclasses.replace(EnvConfig(), render=dataclasses.replace(RenderConfig(), kernel="pallas"))
    kernel_env = make_env(config)
    assert isinstance(kernel_env.observation_renderer, PatchKernel)
    assert not isinstance(env.observation_renderer, PatchKernel)
    states = jax.jit(lambda key: kernel_env.batch_reset(key, 3))(jax.random.key(4))
    data = env.physics(states)
    frames = jax.jit(jax.vmap(kernel_env.render))(data)
    np.testing.assert_array_equal(np.asarray(frames), np.asarray(jax.jit(jax.vmap(env.render))(data)))
    np.testing.assert_array_equal(np.asarray(states.obs[..., -1]), np.asarray(frames))


def test_the_run_header_says_when_the_kernel_draws_the_frames():
    from train.config import PRESETS
    from train.run import envs_line

    config, backend = PRESETS["tiny"], jax.default_backend()
    assert envs_line(config, 1) == f"4 envs on 1 {backend} device(s)"
    render = dataclasses.replace(config.env.render, kernel="pallas")
    kernel_config = dataclasses.replace(config, env=dataclasses.replace(config.env, render=render))
    interpreted = "" if backend == "gpu" else " (interpreted off a GPU)"
    assert envs_line(kernel_config, 1) == f"4 envs on 1 {backend} device(s), frames by the Pallas kernel{interpreted}"
