"""Running study sessions: one participant, one condition, the whole protocol, into the study folder.

`run_study_session` is shared by the real study (`mjx-peg study run`, a person in the window)
and the simulated one; `simulate_study` draws N simulated participants
(`teleop.operators.participant`) and runs each through every condition, headless on CPU, reusing
one compiled `Autopilot`.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from collections.abc import Callable, Sequence

import numpy as np

from mjx_peg.config import EnvConfig
from teleop.config import AutonomyConfig, SessionConfig
from teleop.operators.participant import SimulatedParticipant, draw_participant
from teleop.runtime import Autopilot, Session, SimulatedClock
from teleop.study import results as results_lib
from teleop.study.apparatus import DEFAULT_APPARATUS, ApparatusConfig, TrackedHand
from teleop.study.protocol import procedure_metrics, protocol_legs, run_protocol

FEEDBACK_CHOICES = ("off", "on", "both")


def session_config(mode: str, seed: int, env: EnvConfig | None = None, **overrides) -> SessionConfig:
    """The runtime's configuration for a condition: manual (no policy) or semi-autonomous.

    Args:
        mode: "manual" or "semi".
        seed: seed of the trial starts (the same seed gives the same ring yaws and tool starts).
        env: the task; the manual condition takes the policy's so both conditions share one scene.
        overrides: further `SessionConfig` fields (mapping, ...).
    """
    if mode == "manual":
        autonomy = overrides.pop("autonomy", AutonomyConfig(start_mode="manual", allow_auto=False))
        return SessionConfig(env=env, autonomy=autonomy, seed=seed, **overrides)
    if mode == "semi":
        return SessionConfig(seed=seed, **overrides)
    raise ValueError(f"--condition: {mode!r}; choose manual or semi")


def policy_info(policy, path: str | pathlib.Path | None = None) -> dict | None:
    """What results.json records of the policy: its path and metadata."""
    if policy is None:
        return None
    return {"path": None if path is None else str(path), "metadata": policy.metadata}


def run_study_session(
    study_dir: str | pathlib.Path,
    participant: str,
    condition: str,
    device,
    *,
    policy=None,
    policy_path: str | pathlib.Path | None = None,
    simulated: bool,
    repeats: int = 9,
    time_limit_s: float = 180.0,
    seed: int = 0,
    config: SessionConfig | None = None,
    clock: Callable[[], float] | None = None,
    autopilot: Autopilot | None = None,
    observers: Sequence[Callable] = (),
    hooks: Sequence[Callable] = (),
    run_leg: Callable | None = None,
    on_leg_start: Callable | None = None,
    on_leg_end: Callable | None = None,
    realtime: bool = False,
    extra: Callable[[], dict] | None = None,
    ready: Callable | None = None,
) -> tuple[pathlib.Path, dict]:
    """Runs the protocol for one participant in one condition; writes session.jsonl and results.json.

    Args:
        study_dir: the study folder (created if needed; its kind must match `simulated`).
        participant: the participant's ID.
        condition: "manual", "semi" or "semi-feedback".
        device: the connected input device.
        policy: the policy (semi-autonomous conditions); ignored for manual.
        simulated: the participant is simulated (labels the results).
        extra: called at the end for more results.json fields (the simulated participant's model).
        The rest: as `teleop.runtime.Session` and `protocol.run_protocol`.

    Returns:
        (the session folder, the results written).
    """
    results_lib.check_participant_id(participant)
    if condition not in results_lib.CONDITIONS:
        raise ValueError(f"condition: {condition!r}; choose one of {results_lib.CONDITIONS}")
    mode = "manual" if condition == "manual" else "semi"
    if mode == "semi" and policy is None:
        raise ValueError("--checkpoint: the semi-autonomous condition needs a policy")
    root = results_lib.open_study(study_dir, simulated)
    legs = protocol_legs(repeats)
    env = policy.env_config if policy is not None else None
    config = config if config is not None else session_config(mode, seed, env)
    session_dir = results_lib.new_session_dir(root, participant, condition)
    session = Session(
        device,
        policy if mode == "semi" else None,
        config,
        clock=clock,
        log_path=session_dir / "session.jsonl",
        observers=observers,
        hooks=hooks,
        autopilot=autopilot if mode == "semi" else None,
    )
    with session:
        leg_results = run_protocol(
            session,
            legs,
            time_limit_s=time_limit_s,
            run_leg=run_leg,
            on_leg_start=on_leg_start,
            on_leg_end=on_leg_end,
            realtime=realtime,
            ready=ready,
        )
    payload = results_lib.results_payload(
        participant=participant,
        condition=condition,
        simulated=simulated,
        legs=leg_results,
        procedures=procedure_metrics(leg_results),
        repeats=repeats,
        policy=policy_info(policy if mode == "semi" else None, policy_path),
        device=getattr(device, "name", type(device).__name__),
        extra={"seed": seed, **(extra() if extra is not None else {})},
    )
    results_lib.write_results(session_dir, payload)
    return session_dir, payload


def conditions_for(feedback: str) -> tuple[str, ...]:
    """The conditions a simulated study runs for `--feedback off|on|both`."""
    if feedback not in FEEDBACK_CHOICES:
        raise ValueError(f"--feedback: {feedback!r}; choose one of {FEEDBACK_CHOICES}")
    return {"off": ("manual", "semi"), "on": ("manual", "semi-feedback"), "both": results_lib.CONDITIONS}[feedback]


def _free_ids(study_dir: pathlib.Path, count: int) -> list[str]:
    taken = {p.name.removeprefix("participant_") for p in study_dir.glob("participant_*")}
    ids, number = [], 1
    while len(ids) < count:
        candidate = f"sim{number:02d}"
        if candidate not in taken:
            ids.append(candidate)
        number += 1
    return ids


def simulate_study(
    study_dir: str | pathlib.Path,
    participants: int,
    policy,
    *,
    repeats: int = 9,
    feedback: str = "both",
    seed: int = 0,
    time_limit_s: float = 60.0,
    policy_path: str | pathlib.Path | None = None,
    autopilot: Autopilot | None = None,
    apparatus: ApparatusConfig | None = DEFAULT_APPARATUS,
    workers: int = 1,
    progress: Callable[[str], None] | None = print,
) -> list[pathlib.Path]:
    """Runs N simulated participants through the protocol in every condition (headless, CPU).

    Each participant's parameters are drawn from `teleop.operators.participant.PARAMETERS` (seeded
    by `seed` and the participant's number); the conditions of one participant share the trial starts
    (ring yaws, tool starts) and the participant's own seed, so they differ only by the condition.
    New participants get IDs not yet in the folder (sim01, sim02, ...), so nothing is overwritten.
    The participants' hands reach the runtime through `apparatus` (a depth camera and IMU
    model), or directly with None. `workers` processes share the participants (`run_jobs`).

    Returns:
        The session folders written.
    """
    if not isinstance(participants, int) or participants < 1:
        raise ValueError(f"--participants: must be at least 1, got {participants!r}")
    conditions = conditions_for(feedback)
    protocol_legs(repeats)  # validates repeats before anything is written
    if policy is None:
        raise ValueError("--checkpoint: the simulated study's semi-autonomous condition needs a policy")
    root = results_lib.open_study(study_dir, simulated=True)
    jobs = [
        ParticipantJob(
            root, participant, int(participant.removeprefix("sim")) - 1, conditions,
            dict(repeats=repeats, seed=seed, time_limit_s=time_limit_s, apparatus=apparatus),
        )
        for participant in _free_ids(root, participants)
    ]  # fmt: skip
    return run_jobs(jobs, policy, policy_path, autopilot=autopilot, workers=workers, progress=progress)


@dataclasses.dataclass(frozen=True)
class ParticipantJob:
    """One simulated participant in some conditions: the arguments of `simulate_participant`."""

    study_dir: pathlib.Path
    participant: str
    number: int
    conditions: tuple[str, ...]
    options: dict
    """`simulate_participant`'s keyword arguments (repeats, seed, time_limit_s, params, session, apparatus)."""


def run_jobs(
    jobs: Sequence[ParticipantJob],
    policy,
    policy_path: str | pathlib.Path | None,
    *,
    autopilot: Autopilot | None = None,
    workers: int = 1,
    progress: Callable[[str], None] | None = print,
    on_done: Callable[[ParticipantJob], None] | None = None,
) -> list[pathlib.Path]:
    """Runs the jobs here, or in `workers` processes that each load the policy from `policy_path`.

    `on_done` is told of each job when it is finished.

    The results do not depend on `workers`: each participant's draws are seeded by its number.
    With several workers the progress lines of a participant come when it is done.
    """
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"--workers: must be at least 1, got {workers!r}")
    workers = min(workers, len(jobs))
    if workers <= 1 or policy_path is None:
        autopilot = autopilot if autopilot is not None else make_autopilot(policy)
        folders = []
        for job in jobs:
            folders += _run_job(job, policy, autopilot, policy_path, progress)
            if on_done is not None:
                on_done(job)
        return folders
    import concurrent.futures
    import multiprocessing

    folders = []
    context = multiprocessing.get_context("spawn")  # JAX's threads do not survive a fork
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
        futures = {pool.submit(_job_in_worker, str(policy_path), job): job for job in jobs}
        for future in concurrent.futures.as_completed(futures):
            job_folders, lines = future.result()
            folders += job_folders
            for line in lines if progress is not None else ():
                progress(line)
            if on_done is not None:
                on_done(futures[future])
    return folders


def _run_job(job: ParticipantJob, policy, autopilot, policy_path, progress) -> list[pathlib.Path]:
    return simulate_participant(
        job.study_dir,
        job.participant,
        job.number,
        job.conditions,
        policy,
        autopilot,
        policy_path=policy_path,
        progress=progress,
        **job.options,
    )


_WORKER: dict = {}


def _job_in_worker(policy_path: str, job: ParticipantJob) -> tuple[list[pathlib.Path], list[str]]:
    """A worker process's job: the policy and its compiled autopilot are loaded once per process."""
    if _WORKER.get("path") != policy_path:
        from train.checkpoint import load_policy

        policy = load_policy(policy_path)
        _WORKER.update(path=policy_path, policy=policy, autopilot=make_autopilot(policy))
    lines: list[str] = []
    folders = _run_job(job, _WORKER["policy"], _WORKER["autopilot"], policy_path, lines.append)
    return folders, lines


def make_autopilot(policy) -> Autopilot:
    """A compiled `Autopilot` for the policy in its own scene, to share between sessions."""
    from mjx_peg import scene as scene_lib

    env = policy.env_config
    return Autopilot(policy, scene_lib.load_scene(env.scene_file or scene_lib.asset_path(env.layout)))


def simulate_participant(
    study_dir: pathlib.Path,
    participant: str,
    number: int,
    conditions: Sequence[str],
    policy,
    autopilot: Autopilot,
    *,
    repeats: int,
    seed: int,
    time_limit_s: float,
    policy_path: str | pathlib.Path | None = None,
    params: dict | None = None,
    session: dict | None = None,
    apparatus: ApparatusConfig | None = DEFAULT_APPARATUS,
    progress: Callable[[str], None] | None = print,
) -> list[pathlib.Path]:
    """Simulated participant number `number` (of the study seeded by `seed`) in each condition.

    Args:
        params: operator-model parameters set instead of drawn (`ParticipantParams` fields);
            every other parameter is drawn as in `simulate_study`, from the same stream.
        session: `SessionConfig` fields set for every condition (mapping, tool_region_mm), but
            `autonomy`, which only the semi-autonomous conditions take.
        apparatus: the hand is reported through this depth camera and IMU model
            (`teleop.study.apparatus`); None: the true hand is the controller's signal.
        The rest: as `simulate_study`.
    """
    drawn = draw_participant(np.random.default_rng([seed, number, 1]))
    participant_params = dataclasses.replace(drawn, **(params or {}))
    session_seed = int(np.random.default_rng([seed, number, 2]).integers(2**31))
    folders = []
    for condition in conditions:
        start = time.perf_counter()
        clock = SimulatedClock()
        mode = "manual" if condition == "manual" else "semi"
        overrides = {k: v for k, v in (session or {}).items() if not (mode == "manual" and k == "autonomy")}
        config = session_config(mode, session_seed, policy.env_config, **overrides)
        hand = SimulatedParticipant(
            _geometry(policy.env_config),
            participant_params,
            config.mapping,
            feedback=condition == "semi-feedback",
            clock=clock,
            seed=session_seed,
        )
        device = hand if apparatus is None else TrackedHand(hand, apparatus, seed=session_seed + 1)

        def extra(hand=hand, device=device):
            return {
                "operator": {
                    "model": f"{SimulatedParticipant.__module__}.{SimulatedParticipant.__qualname__}",
                    "params": dataclasses.asdict(hand.params),
                    "feedback": hand.feedback,
                    "identification_s": {str(k): round(v, 4) for k, v in hand.identification_s.items()},
                    "phases": {str(k): v for k, v in hand.phases.items()},
                },
                "apparatus": None if device is hand else device.summary(),
            }

        folder, payload = run_study_session(
            study_dir,
            participant,
            condition,
            device,
            policy=policy,
            policy_path=policy_path,
            simulated=True,
            repeats=repeats,
            time_limit_s=time_limit_s,
            seed=session_seed,
            config=config,
            clock=clock,
            autopilot=autopilot,
            observers=[hand.observe],
            extra=extra,
        )
        folders.append(folder)
        if progress is not None:
            s = payload["summary"]
            t_mean = "n/a" if s["T_s_mean"] is None else f"{s['T_s_mean']:.1f} s"
            progress(
                f"SIMULATED {participant} {condition:<13}: M {s['M_mm_mean']:6.1f} mm, T {t_mean} per procedure; "
                f"{s['legs_failed']} of {s['legs']} legs failed; {time.perf_counter() - start:.1f} s wall"
            )
    return folders


_GEOMETRY_CACHE: dict = {}


def _geometry(env: EnvConfig):
    """The scene's static geometry for an env config (read once)."""
    from mjx_peg import scene as scene_lib
    from mjx_peg.geometry import SceneGeometry

    key = env.scene_file or env.layout
    if key not in _GEOMETRY_CACHE:
        _GEOMETRY_CACHE[key] = SceneGeometry.from_model(
            scene_lib.load_scene(env.scene_file or scene_lib.asset_path(env.layout))
        )
    return _GEOMETRY_CACHE[key]
