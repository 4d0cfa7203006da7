"""Cold XLA compile of the gpu preset's epoch as one program, or as collect + learn in parallel threads."""

import concurrent.futures
import json
import sys
import time

import jax

from train.config import PRESETS
from train.loop import Trainer

mode = sys.argv[1]
t0 = time.perf_counter()
cfg = PRESETS["gpu"]
tr = Trainer(cfg)
rng = jax.random.PRNGKey(0)
shapes = jax.eval_shape(tr._init, rng)
abstract = tr.abstract_state(shapes)


def collect(ts):
    carry = (ts.env_state, ts.replay, ts.episode_return, ts.rng, ts.env_steps, ts.params)
    return jax.lax.scan(tr._rollout_step, carry, None, length=cfg.rollout_steps)


def learn(ts):
    return tr.learn(ts.params, ts.target_params, ts.opt_state, ts.grad_steps, ts.replay, ts.rng)


out = {"mode": mode, "device": jax.devices()[0].device_kind}
t = time.perf_counter()
if mode == "epoch":
    lowered = {"epoch": jax.jit(tr._epoch_fn).lower(abstract)}
else:
    lowered = {"collect": jax.jit(collect).lower(abstract), "learn": jax.jit(learn).lower(abstract)}
out["lower_s"] = time.perf_counter() - t


def comp(name):
    tick = time.perf_counter()
    lowered[name].compile()
    return name, time.perf_counter() - tick


t = time.perf_counter()
with concurrent.futures.ThreadPoolExecutor(2) as pool:
    for name, s in pool.map(comp, lowered):
        out[f"compile_{name}_s"] = s
out["compile_wall_s"] = time.perf_counter() - t
print(json.dumps(out))
