"""Why a policy's greedy episodes fail: stuck (the setpoint unchanged over the last 4 steps,
and whether at the roll or workspace limit), a cycle (the last setpoint seen in the 8 before)
or other. 256 episodes of the MJX env, seed 99, the policy's own env config.

Usage: python3 docs/runs/2026-12-22-failure-kinds.py POLICY_FOLDER
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

import mjx_peg
from train.checkpoint import load_policy

pol = load_policy(sys.argv[1])
env = mjx_peg.make_env(pol.env_config)
n = 256
s = env.batch_reset(jax.random.PRNGKey(99), n)
qf = jax.jit(lambda o: pol.q_values(o))
step = jax.jit(jax.vmap(env.step))
sps, done, succ = [], np.zeros(n, bool), np.zeros(n, bool)
for _t in range(100):
    a = jnp.argmax(qf(s.obs), -1).astype(jnp.int32)
    nxt = step(s, a)
    live = ~done
    sps.append(np.where(live[:, None], np.asarray(nxt.setpoint), np.nan))
    succ |= np.asarray(nxt.terminated) & live
    done |= np.asarray(nxt.done)
    s = nxt
    if done.all():
        break
sps = np.stack(sps, 1)  # n, T, 3
lo, hi = env.task.setpoint_low, env.task.setpoint_high
fail = np.where(~succ)[0]
cats = {"stuck": 0, "cycle": 0, "other": 0}
clamp = {"roll": 0, "x or y": 0}
for i in fail:
    last = sps[i][~np.isnan(sps[i][:, 0])][-9:]
    if np.all(np.abs(last[-4:] - last[-1]) < 1e-6):
        cats["stuck"] += 1
        at = np.isclose(last[-1], lo, atol=1e-6) | np.isclose(last[-1], hi, atol=1e-6)
        clamp["roll"] += bool(at[2])
        clamp["x or y"] += bool(at[0] | at[1])
    elif np.any(np.all(np.abs(last[:-1] - last[-1]) < 1e-6, -1)):
        cats["cycle"] += 1
    else:
        cats["other"] += 1
print(f"success {succ.mean():.3f}; failures {len(fail)}: {cats}; stuck at a limit: {clamp}")
