"""How fast the cpu preset's network learns to read the tool's pose from one frame, supervised.

The probe of 2026-12-22 (docs/benchmarks.md, "Learner ablation"): 24,576 random states (the
tip anywhere in the workspace, any roll, the ring on its positions), rendered as the env does;
the network's auxiliary head is regressed on the tip's offset from the ring, the roll and the
yaw; the median test error of each is printed 8 times along the way.

Usage: [LR=1e-3] [POOL=1] python3 docs/runs/2026-12-22-roll-perception.py IMAGE_SIZE SUPERSAMPLE STEPS
"""

import dataclasses
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import mjx_peg
from mjx_peg.config import EnvConfig, RenderConfig
from train.config import PRESETS
from train.networks import QNetwork

size = int(sys.argv[1])
ss = int(sys.argv[2])
steps = int(sys.argv[3])
roi = tuple(int(v) for v in sys.argv[4].split(",")) if len(sys.argv) > 4 else RenderConfig().roi
env = mjx_peg.make_env(EnvConfig(render=RenderConfig(image_size=size, supersample=ss, roi=roi), instrument="kinematic"))
x0, y0, x1, y1 = env.layout.workspace


def sample(key):
    k1, k2, k3 = jax.random.split(key, 3)
    qpos, _sp, _pos = env.sample_start(k1)
    xy = jax.random.uniform(k2, (2,), minval=jnp.array([x0, y0]) * 1e-3, maxval=jnp.array([x1, y1]) * 1e-3)
    roll = jax.random.uniform(k3, (), minval=-jnp.pi / 2, maxval=jnp.pi / 2)
    qpos = qpos.at[env.task.geometry.tool_qpos[:2]].set(xy).at[env.task.geometry.tool_qpos[3]].set(roll)
    data = mjx_peg.env.mjx.kinematics(env.mjx_model, env.base_data.replace(qpos=qpos))
    ring_xy, yaw = env.ring_pose(data)
    frame = env.render(data)
    _d, _ang = env.measure(data)
    y = jnp.concatenate(
        [(xy - ring_xy) / 0.03, jnp.stack([jnp.cos(2 * roll), jnp.sin(2 * roll), jnp.cos(3 * yaw), jnp.sin(3 * yaw)])]
    )
    return jnp.repeat(frame[..., None], 4, -1), y


gen = jax.jit(jax.vmap(sample))
t = time.perf_counter()
X, Y = [], []
for i in range(24):
    x, y = gen(jax.random.split(jax.random.PRNGKey(i), 1024))
    X.append(np.asarray(x))
    Y.append(np.asarray(y))
X, Y = np.concatenate(X), np.concatenate(Y)
print(f"data {X.shape} in {time.perf_counter() - t:.0f}s", flush=True)
Xtr, Ytr, Xte, Yte = X[:-2048], Y[:-2048], X[-2048:], Y[-2048:]
net = QNetwork(dataclasses.replace(PRESETS["cpu"].network, global_pool=bool(os.environ.get("POOL"))), 27, aux_outputs=8)
params = net.init(jax.random.PRNGKey(0), X[:1], with_aux=True)
opt = optax.adam(float(__import__("os").environ.get("LR", "3e-4")))
st = opt.init(params)


def loss(p, x, y):
    _, a = net.apply(p, x, with_aux=True)
    return jnp.mean((a[:, :6] - y) ** 2)


@jax.jit
def update(p, st, x, y):
    value, g = jax.value_and_grad(loss)(p, x, y)
    u, st = opt.update(g, st, p)
    return optax.apply_updates(p, u), st, value


@jax.jit
def predict(p, x):
    return net.apply(p, x, with_aux=True)[1][:, :6]


def errors(p):
    a = np.asarray(predict(p, Xte))
    y = Yte
    off = np.linalg.norm((a[:, :2] - y[:, :2]) * 30, axis=-1)  # mm
    r_p = np.arctan2(a[:, 3], a[:, 2]) / 2
    r_t = np.arctan2(y[:, 3], y[:, 2]) / 2
    dr = np.degrees(np.abs((r_p - r_t + np.pi / 2) % np.pi - np.pi / 2))
    w_p = np.arctan2(a[:, 5], a[:, 4]) / 3
    w_t = np.arctan2(y[:, 5], y[:, 4]) / 3
    dw = np.degrees(np.abs((w_p - w_t + np.pi / 3) % (2 * np.pi / 3) - np.pi / 3))
    return np.median(off), np.median(dr), np.percentile(dr, 90), np.median(dw)


rng = np.random.default_rng(0)
t = time.perf_counter()
for i in range(1, steps + 1):
    idx = rng.integers(0, len(Xtr), 64)
    params, st, value = update(params, st, Xtr[idx], Ytr[idx])
    if i % (steps // 8) == 0:
        offset, roll, roll_p90, yaw = errors(params)
        print(
            f"{i} {time.perf_counter() - t:.0f}s loss {float(value):.4f} offset {offset:.1f} mm, "
            f"roll med {roll:.1f} p90 {roll_p90:.1f} deg, yaw {yaw:.1f} deg",
            flush=True,
        )
