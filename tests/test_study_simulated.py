"""A small simulated study in CI: 2 participants x (manual, semi, semi + feedback) x 1 procedure.

With a shipped policy (checkpoints/ddqn-gpu, else checkpoints/ddqn-cpu) the semi-autonomous condition must reduce M;
without it (a freshly initialised network, before the checkpoint lands) only the structure,
the labels and the feedback's effect on the identification phase are checked.
"""

import dataclasses
import json
import math
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_peg import scene as scene_lib
from mjx_peg.geometry import SceneGeometry
from teleop.operators import participant as om
from teleop.runtime import Autopilot, Session, SimulatedClock
from teleop.session_log import read_log, trial_metrics
from teleop.study import sweep as sweep_lib
from teleop.study.protocol import Leg, leg_trial
from teleop.study.report import report
from teleop.study.runner import session_config, simulate_study

SHIPPED = [pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / name for name in ("ddqn-gpu", "ddqn-cpu")]
TRAINED = next((path for path in SHIPPED if path.exists()), SHIPPED[0])


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory):
    """The trained policy if it is committed, else freshly initialised params of the CPU preset's network."""
    from train.checkpoint import export_policy

    if TRAINED.exists():
        return TRAINED
    from train.config import PRESETS
    from train.networks import QNetwork

    config = PRESETS["cpu"]
    render = config.env.render
    obs = jnp.zeros((1, render.image_size, render.image_size, render.frame_stack), jnp.uint8)
    params = QNetwork(config.network, 27).init(jax.random.PRNGKey(7), obs)
    path = tmp_path_factory.mktemp("study") / "policy"
    export_policy(path, jax.device_get(params), config, {"note": "fresh params, for tests"})
    return path


@pytest.fixture(scope="module")
def policy(policy_path):
    from train.checkpoint import load_policy

    return load_policy(policy_path)


@pytest.fixture(scope="module")
def autopilot(policy):
    model = scene_lib.load_scene(scene_lib.asset_path(policy.env_config.layout))
    pilot = Autopilot(policy, model)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    pilot.warm_up(data)
    return pilot


@pytest.fixture(scope="module")
def study(policy, autopilot, tmp_path_factory):
    root = tmp_path_factory.mktemp("sim") / "study"
    folders = simulate_study(
        root, 2, policy, repeats=1, feedback="both", seed=5, time_limit_s=40.0, autopilot=autopilot, progress=print
    )
    return root, folders


def test_simulated_study_structure_and_labels(study):
    root, folders = study
    assert json.loads((root / "study.json").read_text())["simulated"] is True
    expected = {f"participant_sim0{p}/{c}" for p in (1, 2) for c in ("manual", "semi", "semi-feedback")}
    assert {f"{f.parent.name}/{f.name}" for f in folders} == expected
    for folder in folders:
        results = json.loads((folder / "results.json").read_text())
        assert results["simulated"] is True and results["label"] == "SIMULATED"
        assert len(results["legs"]) == 3 and len(results["procedures"]) == 1
        assert results["operator"]["model"].endswith("SimulatedParticipant")
        # The results' M and T are the log's, computed from its records alone.
        metrics = trial_metrics(read_log(folder / "session.jsonl"))
        assert [m.M_mm for m in metrics] == pytest.approx([leg["M_mm"] for leg in results["legs"]])
        assert [m.success for m in metrics] == [leg["success"] for leg in results["legs"]]
    text, data = report(root, root / "fig2b.png")
    assert text.startswith("SIMULATED") and "SIMULATED Table 1" in text and (root / "fig2b.png").is_file()
    assert set(data["table1"]["M_mm"]) == {"manual", "semi", "semi-feedback"}
    assert data["correspondence"]["manual"]["rmse_mm"] < 2.0  # the gripper follows the mapped controller
    # The phases of each condition sum to its Table 1 means; only the semi-autonomous ones have AUTO time.
    for condition, m_cell in data["table1"]["M_mm"].items():
        assert sum(data["phases"]["M_mm"][condition].values()) == pytest.approx(m_cell["mean"])
        assert sum(data["phases"]["T_s"][condition].values()) == pytest.approx(data["table1"]["T_s"][condition]["mean"])
        assert (data["phases"]["T_s"][condition]["auto"] > 0) == condition.startswith("semi")
        assert data["phases"]["M_mm"][condition]["carry"] > 0
    print("\n" + text)


def test_manual_legs_succeed_and_the_semi_condition_reduces_m(study, policy):
    root, _ = study
    _, data = report(root)
    rows = data["table1"]["rows"]
    manual = {r["participant"]: r for r in rows if r["condition"] == "manual"}
    assert all(r["complete"] == 1 for r in manual.values())  # the simulated participants can do the task
    if not TRAINED.exists():
        pytest.skip("no trained policy is committed under checkpoints/: M reduction not checked")
    # The policy does the approach (about a third of a manual leg's hand travel): M goes down on
    # average, though the wait, the tremor while waiting and the post-handover probing give some back.
    assert data["table1"]["reduction_pct"]["M_semi"] > 0.0


def test_feedback_shortens_the_identification_after_the_handover(study):
    root, _ = study
    for participant in ("sim01", "sim02"):
        without, with_ = (
            json.loads((root / f"participant_{participant}" / c / "results.json").read_text())["operator"]
            for c in ("semi", "semi-feedback")
        )
        assert with_["feedback"] and not without["feedback"]
        assert with_["params"] == without["params"]  # the same participant in both conditions
        mean = [np.mean(list(r["identification_s"].values())) for r in (without, with_)]
        assert mean[1] < mean[0]


def test_reaction_delay_after_the_takeover_signal(policy, autopilot):
    """The hand keeps still while the policy drives, then moves one simple reaction time after the
    handover (or after its patience ran out)."""
    params = om.ParticipantParams(tremor_rms_mm=0.0, movement_time_cv=0.0, patience_s=3.0)
    clock = SimulatedClock()
    model = scene_lib.load_scene(scene_lib.asset_path(policy.env_config.layout))
    device = om.SimulatedParticipant(SceneGeometry.from_model(model), params, clock=clock, seed=0)
    session = Session(
        device, policy, session_config("semi", 0), clock=clock, observers=[device.observe], autopilot=autopilot
    )
    session.start_trial(leg_trial(session, Leg(0, 0, 1, 2), None, 20.0)[0])
    start = device.latest().position_mm.copy()
    moved = None
    while moved is None and session.time_s < 8.0:
        session.step()
        if np.linalg.norm(device.latest().position_mm - start) > 1e-9:
            moved = session.time_s
    phases = dict((name, t) for t, name in device.phases[0])
    assert "react" in phases and moved is not None
    assert phases["react"] <= 3.0 + 2 * session.dt  # the handover, or the patience of 3 s
    assert (
        phases["react"] + params.simple_rt_s <= moved + 1e-9 <= phases["react"] + params.simple_rt_s + 2.5 * session.dt
    )
    session.close()


# ---------------------------------------------------------------------------------------
# The sweep: one assumed parameter and both scene factors, at the ends of their ranges
# ---------------------------------------------------------------------------------------
def test_crossings_interpolate_the_sign_changes():
    assert sweep_lib.crossings((0.0, 1.0, 2.0), (10.0, -10.0, -30.0)) == [0.5]
    assert sweep_lib.crossings((0.0, 1.0, 2.0, 3.0), (-4.0, 4.0, 12.0, -12.0)) == [0.5, 2.5]
    assert sweep_lib.crossings((0.0, 1.0, 2.0), (5.0, math.nan, -15.0)) == [0.5]  # NaN skipped
    assert sweep_lib.crossings((0.0, 1.0), (3.0, 0.0)) == [1.0]
    assert sweep_lib.crossings((0.0, 1.0), (3.0, 1.0)) == []


@pytest.fixture(scope="module")
def sweep(policy, autopilot, tmp_path_factory):
    factors = [
        dataclasses.replace(sweep_lib.FACTORS["identify_base_s"], values=(0.0, 2.4)),
        dataclasses.replace(sweep_lib.FACTORS["scale"], values=(0.25, 1.0)),
        dataclasses.replace(sweep_lib.FACTORS["region_a_dx_mm"], values=(-30.0, 0.0)),
        dataclasses.replace(sweep_lib.FACTORS["position_noise_mm"], values=(0.0, 2.0)),
        dataclasses.replace(sweep_lib.FACTORS["grip_s"], values=(0.18, 0.45)),
    ]
    root = tmp_path_factory.mktemp("sweep") / "sweep"
    sweep_lib.run_sweep(root, policy, factors, participants=1, repeats=1, seed=3, autopilot=autopilot)
    return root, *sweep_lib.read_sweep(root)


def test_sweep_effects_have_their_signs(sweep):
    _, spec, results = sweep
    identify, scale, region, noise, grip = results
    assert spec["simulated"] is True and [r.factor.name for r in results] == [
        "identify_base_s", "scale", "region_a_dx_mm", "position_noise_mm", "grip_s"
    ]  # fmt: skip
    # The identification runs only in the semi-autonomous condition: the manual one is shared,
    # and three legs with 2.4 s more each take several seconds longer.
    assert identify.M_manual[0] == identify.M_manual[1] and identify.T_manual[0] == identify.T_manual[1]
    assert identify.T_other[1] > identify.T_other[0] + 3.0
    assert identify.reduction("T")[1] < identify.reduction("T")[0]
    # Controller travel is tool travel over the scale: a quarter of the scale, about four times the travel.
    assert scale.M_manual[0] > 3.0 * scale.M_manual[1]
    # Region A 30 mm nearer the board: every leg's approach is 30 mm (60 controller mm) shorter.
    assert region.M_manual[0] < region.M_manual[1] - 90.0
    # Tracking noise: the controller signal strays further from the true hand (whose error is
    # mostly the latency's while it moves), and the gripper follows a noisier signal.
    assert noise.tracking_rmse_mm[1] > noise.tracking_rmse_mm[0]
    assert noise.fig2b_rmse_mm[1] > noise.fig2b_rmse_mm[0] + 0.1
    # The grip time is in both conditions: the manual one is run for each value, and slows.
    assert grip.T_manual[1] > grip.T_manual[0] + 0.5 and grip.T_other[1] > grip.T_other[0] + 0.5
    # Every run completed (the policy handles starts nearer the board).
    assert all(c == "1/1" for r in results for c in r.complete)


def test_sweep_report_is_labelled_and_fits_80_columns(sweep, tmp_path, capsys):
    from mjx_peg.cli import main

    root, spec, results = sweep
    text = sweep_lib.format_sweep(spec, results)
    assert text.startswith("SIMULATED sweep") and max(len(line) for line in text.splitlines()) <= 80
    plot, out = tmp_path / "s.png", tmp_path / "s.json"
    assert main(["study", "report", str(root), "--plot", str(plot), "--json", str(out)]) == 0
    assert "break-even: T at" in capsys.readouterr().out and plot.stat().st_size > 10_000
    data = json.loads(out.read_text())
    first = data["factors"][0]
    assert first["break_even"]["T"] == sweep_lib.crossings(first["factor"]["values"], first["reduction_pct"]["T"])
    assert first["default"] == om.ParticipantParams().identify_base_s


def test_tool_region_moves_the_start_and_is_checked(policy, autopilot):
    clock = SimulatedClock()
    config = session_config("manual", 0, policy.env_config, tool_region_mm=(10.0, -2.0, 12.0, 2.0))
    session = Session(om.SimulatedParticipant(_geometry(policy), clock=clock), None, config, clock=clock)
    session.start_trial(leg_trial(session, Leg(0, 0, 1, 2), None, 20.0)[0])
    assert 10.0 <= session.command.position_mm[0] <= 12.0 and -2.0 <= session.command.position_mm[1] <= 2.0
    session.close()
    with pytest.raises(ValueError, match="tool_region_mm: must be"):
        session_config("manual", 0, tool_region_mm=(12.0, 0.0, 10.0, 1.0))
    outside = session_config("manual", 0, policy.env_config, tool_region_mm=(50.0, -2.0, 70.0, 2.0))
    with pytest.raises(ValueError, match=r"tool_region_mm: .* is outside the workspace"):
        Session(om.SimulatedParticipant(_geometry(policy), clock=clock), None, outside, clock=clock)


def _geometry(policy):
    model = scene_lib.load_scene(scene_lib.asset_path(policy.env_config.layout))
    return SceneGeometry.from_model(model)


def test_the_simulated_hand_reaches_the_runtime_through_the_apparatus(study):
    root, folders = study
    for folder in folders:
        apparatus = json.loads((folder / "results.json").read_text())["apparatus"]
        assert apparatus["config"]["position_noise_mm"] > 0 and apparatus["frames"] > 0
        assert 0 < apparatus["tracking_rmse_mm"] < 20.0
    text, data = report(root)
    assert "SIMULATED tracking: RMS error of the controller signal" in text
    assert set(data["tracking_rmse_mm"]) == {"manual", "semi", "semi-feedback"}


def test_worker_processes_give_the_same_study(study, policy, policy_path, tmp_path):
    root, _ = study
    folders = simulate_study(
        tmp_path / "parallel", 2, policy, repeats=1, feedback="off", seed=5, time_limit_s=40.0,
        policy_path=policy_path, workers=2, progress=None,
    )  # fmt: skip
    assert len(folders) == 4
    for folder in folders:
        twin = root / folder.parent.name / folder.name
        summary = json.loads((folder / "results.json").read_text())["summary"]
        assert summary == json.loads((twin / "results.json").read_text())["summary"]


def test_held_and_swept_factors_become_the_runs_settings(policy):
    overrides = sweep_lib.run_overrides(
        {"identify_base_s": 0.0, "scale": 1.0, "position_noise_mm": 1.0, "auto_pace": 2.0}, policy.env_config
    )
    assert overrides["params"] == {"identify_base_s": 0.0}
    assert overrides["apparatus"].position_noise_mm == 1.0 and overrides["apparatus"].latency_s == 0.035
    assert overrides["session"]["mapping"].scale == 1.0
    assert overrides["session"]["autonomy"].auto_speed_mm_s == 100.0
    assert overrides["session"]["autonomy"].auto_angular_speed_deg_s == 240.0


def test_the_manual_condition_keeps_its_own_autonomy(policy, autopilot, tmp_path):
    from teleop.config import AutonomyConfig
    from teleop.study import results as results_lib
    from teleop.study.runner import simulate_participant

    root = results_lib.open_study(tmp_path / "s", simulated=True)
    fast = AutonomyConfig(auto_speed_mm_s=100.0)
    (folder,) = simulate_participant(
        root, "sim01", 0, ("manual",), policy, autopilot, repeats=1, seed=2, time_limit_s=40.0,
        session={"autonomy": fast}, progress=None,
    )  # fmt: skip
    header = read_log(folder / "session.jsonl")[0]
    assert header["config"]["autonomy"]["start_mode"] == "manual" and not header["config"]["autonomy"]["allow_auto"]
