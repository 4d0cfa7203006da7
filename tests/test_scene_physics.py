"""The scene is physically usable for the manual part of the task, in MuJoCo (C).

A scripted grasp, lift, carry and place (`mjx_peg.scripted`) must put the ring over another
peg in at least 95 of 100 randomized trials: random ring yaw, random source position (the
paper's positions 1-3), another of them as the destination, the instrument starting at a
random point of region A at the coarse-control tip height. `pytest -s` shows the count.
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np
import pytest

from mjx_peg import scene, scripted
from mjx_peg.dimensions import scene_dimensions
from mjx_peg.task import grasp_errors

_MM = 1e-3
NUM_TRIALS = 100
MIN_SUCCESSES = 95


@pytest.fixture(scope="module")
def model():
    return scene.load_scene(scene.asset_path("paper"))


@pytest.fixture(scope="module")
def layout():
    return scene_dimensions("paper").layout


def position_xy(model, layout, position: int) -> np.ndarray:
    """Centre (m) of the peg at a position in the paper's numbering (1, 2, 3)."""
    return model.geom(f"peg_{layout.positions[position - 1]}").pos[:2].copy()


def random_start(model, data, layout, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Ring on a random position with a random yaw, tool at rest at a random point of region A.

    Returns:
        (source_xy, destination_xy): the pegs the ring starts on and must go to.
    """
    source, destination = rng.choice([1, 2, 3], size=2, replace=False)
    mujoco.mj_resetData(model, data)
    scripted.place_ring(model, data, position_xy(model, layout, source), rng.uniform(0.0, 2.0 * math.pi))
    x0, y0, x1, y1 = layout.region_a
    tip = [rng.uniform(x0, x1) * _MM, rng.uniform(y0, y1) * _MM, layout.tip_height * _MM]
    jaw = math.radians(scene_dimensions("paper").instrument.jaw_open_deg)
    scripted.place_tool(model, data, tip, rng.uniform(-math.pi / 2, math.pi / 2), jaw)
    return position_xy(model, layout, source), position_xy(model, layout, destination)


def test_ring_on_peg_at_start(model, layout):
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    for _ in range(10):
        source, destination = random_start(model, data, layout, rng)
        assert scripted.ring_on_peg(model, data, source)
        assert not scripted.ring_on_peg(model, data, destination)
        mujoco.mj_step(model, data)
        assert scripted.ring_on_peg(model, data, source)


def test_ring_on_peg_false_when_moved_away(model, layout):
    data = mujoco.MjData(model)
    peg = position_xy(model, layout, 2)
    scripted.place_ring(model, data, peg, 0.4)
    assert scripted.ring_on_peg(model, data, peg)
    # Off the peg sideways (further than the hole's circumradius, 8 mm) ...
    for angle in np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False):
        scripted.place_ring(model, data, peg + 10 * _MM * np.array([math.cos(angle), math.sin(angle)]), 0.4)
        assert not scripted.ring_on_peg(model, data, peg)
    # ... just off, with a wall over the peg's centre ...
    geometry = scripted.SceneGeometry.from_model(model)
    scripted.place_ring(model, data, peg - geometry.wall_midpoints[0, :2], 0.0)
    assert not scripted.ring_on_peg(model, data, peg)
    # ... and centred but lifted above the peg.
    scripted.place_ring(model, data, peg, 0.4)
    data.qpos[geometry.ring_qpos + 2] += 30 * _MM
    mujoco.mj_forward(model, data)
    assert not scripted.ring_on_peg(model, data, peg)


def test_approach_aligns_jaws_with_wall(model, layout):
    """Above the wall before descending, the tip is over its midpoint with the jaws across it."""
    data = mujoco.MjData(model)
    geometry = scripted.SceneGeometry.from_model(model)
    config = scripted.TransferConfig(grasp_jitter_mm=0.0)
    rng = np.random.default_rng(2)
    for wall in range(len(geometry.wall_midpoints)):
        random_start(model, data, layout, rng)
        start = scripted.tool_setpoint(geometry, data)
        ring_pos, ring_mat = scripted.ring_pose(geometry, data)
        waypoints, _ = scripted.plan_grasp(geometry, config, start, ring_pos, ring_mat, wall)
        scripted.follow(model, data, geometry, waypoints[:3])  # travel and roll, down to above the wall, dwell
        tip = data.site(scene.TIP_SITE)
        d_mm, angle_deg, side = grasp_errors(
            tip.xpos[:2] / _MM,
            tip.xmat.reshape(3, 3)[:2, 0],
            ring_pos[:2] / _MM,
            ring_mat[:2, :2],
            geometry.wall_midpoints[:, :2] / _MM,
            geometry.wall_normals[:, :2],
        )
        assert int(side) == wall
        assert float(d_mm) < 0.1
        assert float(angle_deg) < 0.5


def test_scripted_transfer_succeeds_95_of_100(model, layout):
    data = mujoco.MjData(model)
    rng = np.random.default_rng(2024)
    successes, failures = 0, []
    start = time.perf_counter()
    for trial in range(NUM_TRIALS):
        source, destination = random_start(model, data, layout, rng)
        assert scripted.ring_on_peg(model, data, source)
        if scripted.transfer(model, data, destination, rng):
            successes += 1
        else:
            ring = data.body(scene.RING_BODY).xpos / _MM
            failures.append(f"trial {trial}: ring at {np.round(ring, 1)} mm, destination {destination / _MM} mm")
    seconds = time.perf_counter() - start
    print(f"\nscripted transfer: {successes}/{NUM_TRIALS} on the destination peg in {seconds:.1f} s")
    assert successes >= MIN_SUCCESSES, f"{successes}/{NUM_TRIALS} successes:\n" + "\n".join(failures)
