"""`mjx-peg bench runtime`: the runtime's real-time factor and the policy's latency per decision.

Three measurements on this machine's CPU, each on the real runtime (MuJoCo C physics with
contacts, the shared renderer on the `MjData`, the Q-network from a policy folder):

1. AUTO, as fast as possible: trials in which only the policy drives (a still hand that never
   overrides), restarted from a fresh start whenever the policy hands over or gives up.
   Reports the real-time factor (simulated s per s of computing), the latency of each
   decision (render + frame stack + network + d/angle: one jitted call) and the physics' share.
2. MANUAL, as fast as possible: the scripted operator's transfer (no policy, no rendering).
3. AUTO paced to the wall clock for a few seconds: ticks that fell behind by more than a
   control period;
4. AUTO's success in the runtime: `--sessions` seeded sessions (the ring on positions 1, 2, 3
   in turn, a still hand), each run until the policy hands over at the coarse goal, loops or
   spends its decision budget: the runtime's counterpart of `mjx-peg eval`.

Without `--checkpoint` (and with nothing under checkpoints/) it uses freshly initialised
params of the CPU preset's network: the same network size, so the same latency.
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import time

import numpy as np

from benchmarks.host import cpu_model
from mjx_peg.usage import ArgumentParser


def _fresh_policy(tmp: pathlib.Path):
    import jax
    import jax.numpy as jnp

    from train.checkpoint import export_policy, load_policy
    from train.config import PRESETS
    from train.networks import QNetwork

    config = PRESETS["cpu"]
    obs = jnp.zeros((1, *config.env.observation_shape), jnp.uint8)
    params = QNetwork(config.network, 27).init(jax.random.PRNGKey(0), obs)
    export_policy(tmp / "policy", jax.device_get(params), config, {"note": "fresh params (bench)"})
    return load_policy(tmp / "policy")


class _StillHand:
    """A device whose hand never moves (so AUTO is never overridden)."""

    name = "still hand"

    def __init__(self, clock):
        self.clock = clock

    def latest(self):
        from teleop.devices.base import ControllerSample

        return ControllerSample(self.clock(), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))


def _summary(values) -> dict:
    values = np.asarray(values, float)
    if values.size == 0:
        return {"count": 0}
    return {
        "count": int(values.size),
        "median_ms": round(float(np.median(values)), 3),
        "p95_ms": round(float(np.percentile(values, 95)), 3),
        "max_ms": round(float(values.max()), 3),
    }


def run_bench(
    policy,
    auto_seconds: float = 20.0,
    realtime_seconds: float = 5.0,
    seed: int = 0,
    autopilot=None,
    sessions: int = 100,
) -> dict:
    """Runs the measurements; returns their figures as a dict.

    Args:
        policy: a loaded `train.checkpoint.Policy`.
        auto_seconds: simulated seconds of AUTO, as fast as possible.
        realtime_seconds: seconds of AUTO paced to the wall clock (0: skip).
        seed: seed of the trials' starts.
        autopilot: a prebuilt `teleop.runtime.Autopilot` for this policy and scene (else built here).
        sessions: seeded sessions for AUTO's success (0: skip).
    """
    import mujoco

    from mjx_peg import scene as scene_lib
    from mjx_peg.scripted import SceneGeometry
    from teleop.autonomy import Mode
    from teleop.config import AutonomyConfig, SessionConfig, TrialConfig
    from teleop.operators.scripted import ScriptedOperator
    from teleop.runtime import Autopilot, RealTimePacer, Session, SimulatedClock

    clock = SimulatedClock()
    config = SessionConfig(autonomy=AutonomyConfig(auto_max_decisions=250), seed=seed)
    build_start = time.perf_counter()
    compile_s = 0.0
    if autopilot is None:
        env = policy.env_config
        model = scene_lib.load_scene(env.scene_file or scene_lib.asset_path(env.layout))
        autopilot = Autopilot(policy, model)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        compile_s = autopilot.warm_up(data)
    session = Session(_StillHand(clock), policy, config, clock=clock, autopilot=autopilot)
    build_s = time.perf_counter() - build_start

    def auto_stretch(seconds: float, realtime: bool) -> dict:
        ticks, latencies, compute, physics, late, trials = 0, [], 0.0, 0.0, 0, 0
        wall_start, sim_start = time.perf_counter(), session.time_s
        pacer = RealTimePacer(session) if realtime else None
        while session.time_s - sim_start < seconds:
            if session.trial_done or session.mode is Mode.HOLD:
                session.stop_trial()
                session.start_trial(TrialConfig(source_position=1 + trials % 3, target_position=1 + (trials + 1) % 3))
                trials += 1
            info = session.step()
            ticks += 1
            compute += info.compute_ms
            physics += info.physics_ms
            if info.latency_ms is not None:
                latencies.append(info.latency_ms)
            if pacer is not None:
                late += pacer.lag_s() > session.dt
                pacer.catch_up()
                time.sleep(pacer.wait_s())
        sim_s = session.time_s - sim_start
        wall_s = time.perf_counter() - wall_start
        return {
            "sim_s": round(sim_s, 3),
            "wall_s": round(wall_s, 3),
            "ticks": ticks,
            "trials": trials,
            "real_time_factor": round(sim_s / (compute / 1e3), 2),
            "tick_compute_ms": round(compute / ticks, 3),
            "tick_physics_ms": round(physics / ticks, 3),
            "decision_latency": _summary(latencies),
            "late_ticks": late,
            "wall_over_sim": round(wall_s / sim_s, 3),
        }

    auto = auto_stretch(auto_seconds, realtime=False)
    realtime = auto_stretch(realtime_seconds, realtime=True) if realtime_seconds > 0 else None
    session.close()
    success = auto_success(policy, session.autopilot, sessions, seed) if sessions > 0 else None

    # MANUAL: the scripted operator's transfer, without the policy.
    manual_clock = SimulatedClock()
    model = session.model
    operator = ScriptedOperator(SceneGeometry.from_model(model), config.mapping, clock=manual_clock)
    manual_config = SessionConfig(autonomy=AutonomyConfig(start_mode="manual", allow_auto=False), seed=seed)
    with Session(operator, None, manual_config, clock=manual_clock, observers=[operator.observe]) as manual_session:
        result, stats = manual_session.run_trial(TrialConfig(source_position=1, target_position=2))
    manual = {
        "success": result.success,
        "T_s": result.T_s,
        "M_mm": round(result.M_mm, 1),
        "sim_s": round(stats.sim_s, 3),
        "real_time_factor": round(stats.real_time_factor, 2),
        "tick_compute_ms": round(1e3 * stats.compute_s / stats.ticks, 3),
    }
    return {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": {
            "cpu_count": os.cpu_count(),
            "processor": cpu_model(),
            "load_average": [round(v, 2) for v in os.getloadavg()],
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
        },
        "policy": policy.metadata,
        "control_period_s": session.dt,
        "setup_s": round(build_s, 2),
        "compile_s": round(compile_s, 2),
        "auto": auto,
        "auto_realtime": realtime,
        "auto_success": success,
        "manual": manual,
    }


def auto_success(policy, autopilot, sessions: int, seed: int = 0) -> dict:
    """How often AUTO reaches the coarse goal in the runtime: `sessions` seeded sessions, a still hand.

    Session `k` has seed `seed + k`, the ring on position 1 + k % 3 (random yaw) and the tool in
    region A; it runs until the policy hands over, loops or gives up.
    """
    from teleop.config import SessionConfig, TrialConfig
    from teleop.runtime import Session, SimulatedClock

    endings = {"handover": 0, "auto looping": 0, "auto gave up": 0}
    handover_s, decisions = [], []
    for k in range(sessions):
        clock = SimulatedClock()
        with Session(_StillHand(clock), policy, SessionConfig(seed=seed + k), clock=clock, autopilot=autopilot) as s:
            position = 1 + k % 3
            s.start_trial(TrialConfig(source_position=position, target_position=1 + position % 3))
            ending = None
            while ending is None and not s.trial_done:
                ending = next((e for e in s.step().events if e in endings), None)
            endings[ending or "auto gave up"] += 1
            result = s.stop_trial()
            if ending == "handover":
                handover_s.append(s.time_s)
                decisions.append(result.decisions)
    return {
        "sessions": sessions,
        "endings": endings,
        "success_rate": endings["handover"] / sessions,
        "handover_s_median": round(float(np.median(handover_s)), 3) if handover_s else None,
        "decisions_median": float(np.median(decisions)) if decisions else None,
    }


def format_report(report: dict) -> str:
    """The report as a few lines of text."""
    auto, manual, realtime = report["auto"], report["manual"], report["auto_realtime"]
    lat = auto["decision_latency"]
    lines = [
        f"control period {1e3 * report['control_period_s']:.0f} ms (AUTO decides after each paced move); "
        f"setup {report['setup_s']} s, compile {report['compile_s']} s",
        f"AUTO   : real-time factor {auto['real_time_factor']:.2f} over {auto['sim_s']:.1f} simulated s "
        f"({auto['ticks']} ticks, {auto['trials']} restarts); tick {auto['tick_compute_ms']:.2f} ms "
        f"(physics {auto['tick_physics_ms']:.2f} ms)",
        f"         decision latency: median {lat['median_ms']:.2f} ms, p95 {lat['p95_ms']:.2f} ms, "
        f"max {lat['max_ms']:.2f} ms over {lat['count']} decisions",
        f"MANUAL : real-time factor {manual['real_time_factor']:.2f} (tick {manual['tick_compute_ms']:.2f} ms); "
        f"scripted transfer {'succeeded' if manual['success'] else 'failed'}, T {manual['T_s']} s, "
        f"M {manual['M_mm']} mm",
    ]
    if realtime:
        lines.append(
            f"AUTO paced to the wall clock: {realtime['sim_s']:.1f} s simulated in {realtime['wall_s']:.2f} s, "
            f"{realtime['late_ticks']} of {realtime['ticks']} ticks late by more than a period"
        )
    success = report.get("auto_success")
    if success:
        e = success["endings"]
        trained = report["policy"].get("success_rate") if isinstance(report["policy"], dict) else None
        lines.append(
            f"AUTO success: the coarse goal in {e['handover']} of {success['sessions']} seeded sessions "
            f"({100 * success['success_rate']:.1f}%; looping {e['auto looping']}, gave up {e['auto gave up']}), "
            f"handover after {success['handover_s_median']} s (median)"
            + ("" if trained is None else f"; the policy's evaluation at export: {100 * trained:.1f}%")
        )
    return "\n".join(lines)


def bench_main(argv: list[str]) -> int:
    """`mjx-peg bench runtime [--checkpoint PATH] [--seconds S] [--realtime-seconds S] [--json PATH]`."""
    import tempfile

    parser = ArgumentParser(prog="mjx-peg bench runtime", description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", help="policy folder; default: newest under checkpoints/, else fresh params")
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds of AUTO, as fast as possible")
    parser.add_argument("--realtime-seconds", type=float, default=5.0, help="seconds of AUTO paced to the wall clock")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sessions", type=int, default=100, help="seeded sessions for AUTO's success (0: skip)")
    parser.add_argument("--json", type=pathlib.Path, help="also write the report as JSON")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    if args.seconds <= 0 or args.realtime_seconds < 0:
        raise ValueError("--seconds: must be positive (and --realtime-seconds non-negative)")
    if args.sessions < 0:
        raise ValueError("--sessions: must be non-negative")
    from teleop.cli import newest_policy
    from train.checkpoint import load_policy

    path = args.checkpoint or newest_policy()
    with tempfile.TemporaryDirectory() as tmp:
        policy = load_policy(path) if path else _fresh_policy(pathlib.Path(tmp))
        report = run_bench(policy, args.seconds, args.realtime_seconds, args.seed, sessions=args.sessions)
    report["policy_path"] = str(path) if path else None
    report["command"] = "mjx-peg bench runtime " + " ".join(argv)
    print(format_report(report))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
