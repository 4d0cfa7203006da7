"""The shipped checkpoint on MuJoCo (C) physics: within 5 points of its MJX success rate.

Both sides run the same 20 episodes (`train.sim_to_sim`), MuJoCo with the full scene
(contacts, gravity, the constraint solver), in a background job.
"""

import json
import os
import pathlib
import sys
import textwrap

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "checkpoints" / "ddqn-gpu"  # the shipped GPU policy (99.2% greedy success)
EPISODES = 20

SIM_TO_SIM_JOB = textwrap.dedent(
    """
    import json, sys
    from train.checkpoint import load_policy
    from train.sim_to_sim import compare

    result = compare(load_policy(sys.argv[1]), episodes=int(sys.argv[2]), seed=7, contacts=True)
    print("RESULT " + json.dumps({
        "mjx": result.mjx.success.tolist(), "mujoco": result.mujoco.success.tolist(),
        "mjx_final_d": result.mjx.final_distance_mm.tolist(),
        "mujoco_final_d": result.mujoco.final_distance_mm.tolist(),
    }))
    """
)
BACKGROUND_JOBS = {
    "sim_to_sim": (
        [sys.executable, "-c", SIM_TO_SIM_JOB, str(CHECKPOINT), str(EPISODES)],
        {**os.environ, "JAX_PLATFORMS": "cpu"},
    )
}


@pytest.fixture(scope="module")
def sim_to_sim_job(background_jobs):
    return background_jobs


def test_mujoco_success_is_within_5_points_of_mjx(sim_to_sim_job):
    result = sim_to_sim_job.result("sim_to_sim", timeout=1200)
    mjx, mujoco = (sum(result[side]) / EPISODES for side in ("mjx", "mujoco"))
    print(f"\nsim-to-sim on {EPISODES} episodes: MJX {mjx:.0%}, MuJoCo (C) {mujoco:.0%}; {json.dumps(result)}")
    assert len(result["mjx"]) == len(result["mujoco"]) == EPISODES
    assert mjx >= 0.8, "the shipped policy succeeds 99.2% of the time; far less means its frames or physics changed"
    assert abs(mujoco - mjx) <= 0.05 + 1e-9
