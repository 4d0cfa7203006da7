"""What the Q-network costs collect's compile: the `gpu-sample-rich` preset's collect program
compiled alone, cold, as it is and with the policy's actions drawn at random (no network in
the program), one after the other, each twice in turns. One JSON line per compile.

    MJX_PEG_COMPILE_CACHE=off python3 docs/runs/2026-12-24-collect-compile.py pallas

A first epoch that only explores (epsilon 1 until `learning_starts`) would need no network;
this measures whether such a program would compile much sooner than collect does.
"""

import dataclasses
import json
import sys
import time

import jax

import mjx_peg  # noqa: F401  (mjx-peg's XLA flags, before JAX starts)
from train.config import PRESETS
from train.loop import Trainer

config = PRESETS[sys.argv[2] if len(sys.argv) > 2 else "gpu-sample-rich"]
render = dataclasses.replace(config.env.render, kernel=sys.argv[1])
config = dataclasses.replace(config, env=dataclasses.replace(config.env, render=render))


def random_act(self, params, obs, keys, epsilon):
    return jax.random.randint(keys[0], obs.shape[:1], 0, self.network.num_actions)


for variant in ("network", "random", "network", "random"):
    trainer = Trainer(config)
    if variant == "random":
        object.__setattr__(trainer.algorithm, "act", random_act.__get__(trainer.algorithm))
    abstract = trainer.abstract_state(jax.eval_shape(trainer._init, jax.random.PRNGKey(0)))
    tick = time.perf_counter()
    lowered = trainer._jit_half(trainer._collect_fn, abstract).lower(abstract)
    traced = time.perf_counter()
    lowered.compile()
    done = time.perf_counter()
    print(
        json.dumps(
            {
                "device": jax.devices()[0].device_kind,
                "collect": variant,
                "trace_s": traced - tick,
                "compile_s": done - traced,
            }
        ),
        flush=True,
    )
