"""Where the kinematic env's step goes, by part, at N envs (median ms of timed calls).

    python3 docs/runs/2026-12-23-step-breakdown.py N [N ...]

Parts, each its own jitted program on the same reached states: the whole step (Pallas kernel
frames), the step with the kernel's frame replaced by the static geoms' frame (everything but
the drawing), the poses and the task's measures alone, the kernel's frames alone, and the
frame stack's push alone. One JSON line per N.
"""

import json
import statistics
import sys
import time

import jax
import jax.numpy as jnp

import mjx_peg  # noqa: F401  (mjx-peg's XLA flags, before JAX starts)
from mjx_peg.config import EnvConfig, RenderConfig
from mjx_peg.env import PegTransferEnv


class StaticFrame:
    """A renderer stand-in: every frame is the static geoms' frame (no drawing)."""

    def __init__(self, renderer):
        self.frame_array = jnp.asarray(renderer.renderer.static_frame)

    def frame(self, geom_xpos, geom_xmat):
        return self.frame_array + 0 * geom_xpos[0, 0].astype(jnp.uint8)


def timed(fn, args, calls=10):
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(calls):
        tick = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - tick)
    return 1e3 * statistics.median(times)


env = PegTransferEnv(EnvConfig(instrument="kinematic", render=RenderConfig(kernel="pallas")))
no_drawing = env.with_observation_renderer(StaticFrame(env.observation_renderer))
report = {"device": jax.devices()[0].device_kind, "results": []}
for n in map(int, sys.argv[1:]):
    key = jax.random.PRNGKey(0)
    states = jax.jit(env.batch_reset, static_argnums=1)(key, n)
    actions = jax.random.randint(key, (n,), 0, env.num_actions)
    step = jax.jit(env.batch_step)
    for _ in range(3):  # a few steps in, some episodes done
        states = step(states, actions)
    data = jax.jit(env.physics)(states)
    reset = states.done

    def poses(states, actions):
        _, start = jax.vmap(jax.random.split, out_axes=1)(states.rng)
        data, _, _ = jax.vmap(env._kinematic_advance)(states, actions, states.done, start)
        return jax.vmap(env.measure_grasp)(data)

    frame = jax.jit(jax.vmap(env.render))(data)
    row = {
        "num_envs": n,
        "step_ms": timed(step, (states, actions)),
        "step_without_drawing_ms": timed(jax.jit(no_drawing.batch_step), (states, actions)),
        "poses_and_measures_ms": timed(jax.jit(poses), (states, actions)),
        "frames_ms": timed(jax.jit(jax.vmap(env.render)), (data,)),
        "push_ms": timed(jax.jit(jax.vmap(env.task.push_frame)), (states.obs, frame, reset)),
    }
    print(json.dumps(row), flush=True)
    report["results"].append(row)
