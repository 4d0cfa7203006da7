"""Render alone, `jax.vmap(PatchKernel(...).frame)` at N envs, for several Triton warp counts,
against the pure-JAX renderer in patches on the same poses (median ms of timed calls).

    python3 docs/runs/2026-12-23-kernel-warps.py N [N ...]
"""

import json
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_peg.config import EnvConfig
from mjx_peg.env import PegTransferEnv
from mjx_peg.patch_kernel import PatchKernel


def timed(fn, *args, calls=20):
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(calls):
        tick = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - tick)
    return 1e3 * statistics.median(times)


env = PegTransferEnv(EnvConfig(instrument="kinematic"))
xpos, xmat = env.reachable_geom_poses()
rng = np.random.default_rng(0)
report = {"device": jax.devices()[0].device_kind, "results": []}
for n in map(int, sys.argv[1:]):
    idx = rng.integers(0, len(xpos), n)
    px, pm = jnp.asarray(xpos[idx], jnp.float32), jnp.asarray(xmat[idx], jnp.float32)
    ref_fn = jax.jit(jax.vmap(env.observation_renderer.frame))
    ref = np.asarray(ref_fn(px, pm))
    row = {"num_envs": n, "pure_jax_ms": timed(ref_fn, px, pm)}
    for warps in (2, 4, 8):
        fn = jax.jit(jax.vmap(PatchKernel(env.observation_renderer, num_warps=warps).frame))
        tick = time.perf_counter()
        out = np.asarray(fn(px, pm))
        compile_s = time.perf_counter() - tick
        diff = np.abs(out.astype(int) - ref.astype(int))
        row[f"warps_{warps}"] = {
            "ms": timed(fn, px, pm),
            "compile_s": compile_s,
            "frames_equal": float(np.mean(diff.reshape(n, -1).max(1) == 0)),
            "max_diff": int(diff.max()),
        }
    print(json.dumps(row), flush=True)
    report["results"].append(row)
