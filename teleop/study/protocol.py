"""The user study's protocol as data, and a runner that takes a session through it.

The paper's procedure: grasp the ring at position 1 and transfer it to position 2; reset the
instrument to region A; 2 to 3; reset; 3 to 1. The procedure is repeated 9 times, in the manual
and in the semi-autonomous condition. Here each transfer is a *leg*, one runtime trial.

Every leg starts from a well-defined state: the instrument reset to region A (the runtime's
trial start), and the ring on the leg's start peg. After a successful leg the ring already is
there and stays as the transfer left it; at the very first leg, or if the previous leg failed
(the ring is elsewhere), it is re-seated on the start peg, and the leg's record says so
(`reseated`, `reseat_reason`), in the results and in the session log (a "study_leg" record).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

from mjx_peg import scripted
from mjx_peg.dimensions import MM
from teleop.config import TrialConfig

LEG_SEQUENCE: tuple[tuple[int, int], ...] = ((1, 2), (2, 3), (3, 1))
"""(start position, target position) of the legs of one procedure."""

ENDING_REASONS = ("stopped", "input ended")
"""Trial end reasons that end the session (the person stopped it; the recorded input ended)."""

PAPER_REPEATS = 9
"""The paper's participants carried out the procedure nine times."""


@dataclasses.dataclass(frozen=True)
class Leg:
    """One transfer of the protocol."""

    procedure: int
    """Repeat of the procedure it belongs to (0 first)."""
    index: int
    """Its place in the procedure (0, 1, 2)."""
    source: int
    """Position the ring starts on."""
    target: int
    """Position the ring must end on."""

    @property
    def number(self) -> int:
        """Its place in the whole protocol (0 first)."""
        return 3 * self.procedure + self.index


def protocol_legs(repeats: int = PAPER_REPEATS) -> list[Leg]:
    """The legs of the protocol: 1 to 2, reset, 2 to 3, reset, 3 to 1; `repeats` times (3 x repeats legs)."""
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats: must be a whole number of at least 1, got {repeats!r}")
    return [
        Leg(procedure, index, source, target)
        for procedure in range(repeats)
        for index, (source, target) in enumerate(LEG_SEQUENCE)
    ]


@dataclasses.dataclass(frozen=True)
class LegResult:
    """What one leg gave: the runtime's trial result with the protocol's bookkeeping."""

    leg: Leg
    trial: int
    """Index of the runtime trial (in the session log)."""
    success: bool
    reason: str
    """"complete", "time limit", "stopped" or "input ended"."""
    T_s: float | None
    """Completion time (None if the leg failed)."""
    M_mm: float
    """Controller travel during the leg."""
    duration_s: float
    decisions: int
    """Policy decisions made in the leg."""
    reseated: bool
    """The ring was put on the start peg by the protocol (not left there by the previous leg)."""
    reseat_reason: str | None
    """"first leg", "previous leg failed" or "ring not on the start peg"; None if not re-seated."""
    handover_s: float | None
    """Time into the leg of the policy's handover (None: none)."""
    override_s: float | None
    """Time into the leg of the person's override (None: none)."""

    def as_dict(self) -> dict:
        """Plain JSON-able data."""
        data = dataclasses.asdict(self)
        data["leg"] = dataclasses.asdict(self.leg)
        return data


def leg_trial(session, leg: Leg, previous: LegResult | None, time_limit_s: float) -> tuple[TrialConfig, str | None]:
    """The runtime trial that starts `leg` from a well-defined state, and why the ring is re-seated (or None).

    The instrument is always reset to region A (the runtime draws its point and roll); the ring
    stays where it is if it rests on the leg's start peg after a successful leg, otherwise it is
    placed there (with a random yaw).
    """
    if previous is None:
        reason = "first leg"
    elif not previous.success:
        reason = "previous leg failed"
    elif not scripted.ring_on_peg(session.model, session.data, session.peg_mm(leg.source) * MM):
        reason = "ring not on the start peg"
    else:
        reason = None
    source = leg.source if reason is not None else None
    return TrialConfig(source_position=source, target_position=leg.target, time_limit_s=time_limit_s), reason


def _event_time(result, name: str, start_s: float) -> float | None:
    return next((round(t - start_s, 6) for t, event in result.events if event == name), None)


def run_protocol(
    session,
    legs: Sequence[Leg],
    *,
    time_limit_s: float = 180.0,
    run_leg: Callable | None = None,
    on_leg_start: Callable[[Leg, TrialConfig, str | None], None] | None = None,
    on_leg_end: Callable[[LegResult], None] | None = None,
    realtime: bool = False,
    ready: Callable[[object], bool] | None = None,
) -> list[LegResult]:
    """Takes a session through the legs; returns one `LegResult` per leg run.

    Args:
        session: a `teleop.runtime.Session` (manual or semi-autonomous).
        legs: the protocol (`protocol_legs`).
        time_limit_s: a leg fails if it is not complete after this long.
        run_leg: runs one started trial to its end and returns its `TrialResult` (e.g. in the
            window); None: `session.run(realtime)`.
        on_leg_start: told of each leg before it starts (instructions for a person).
        on_leg_end: told of each leg's result.
        realtime: pace the default runner to the wall clock.
        ready: called with the session once the leg's start is staged (ring and instrument in
            place) and before its clock starts; it may wait for the person (the window waits
            for Enter). False: the person stopped (the leg is recorded as "stopped").

    A leg ended as "stopped" (the window closed) or "input ended" (a recorded controller
    clip played out) ends the protocol.
    """
    results: list[LegResult] = []
    for leg in legs:
        trial, reason = leg_trial(session, leg, results[-1] if results else None, time_limit_s)
        if on_leg_start is not None:
            on_leg_start(leg, trial, reason)
        session.stage_trial(trial)
        go = ready is None or ready(session)
        session.start_trial(trial)
        start_s = session.time_s
        if not go:
            result = session.stop_trial()
        else:
            result = run_leg(session) if run_leg is not None else session.run(realtime=realtime)[0]
        if result is None:
            result = session.stop_trial()
        leg_result = LegResult(
            leg=leg,
            trial=result.trial,
            success=result.success,
            reason=result.reason,
            T_s=result.T_s,
            M_mm=result.M_mm,
            duration_s=result.duration_s,
            decisions=result.decisions,
            reseated=reason is not None,
            reseat_reason=reason,
            handover_s=_event_time(result, "handover", start_s),
            override_s=_event_time(result, "override", start_s),
        )
        if session.log is not None:
            session.log.write({"type": "study_leg", "t": session.time_s, **leg_result.as_dict()})
        results.append(leg_result)
        if on_leg_end is not None:
            on_leg_end(leg_result)
        if result.reason in ENDING_REASONS:
            break
    return results


@dataclasses.dataclass(frozen=True)
class ProcedureMetrics:
    """M and T of one procedure (its three legs)."""

    procedure: int
    M_mm: float
    """Controller travel over the procedure's legs."""
    T_s: float | None
    """Completion time: the sum of its legs' times (None if a leg failed)."""
    success: bool
    """Every leg succeeded."""
    legs: int
    """Legs run."""
    reseats: int
    """Legs whose ring the protocol re-seated after a failure (the first leg's placement not counted)."""


def procedure_metrics(legs: Sequence[LegResult]) -> list[ProcedureMetrics]:
    """Per procedure: M summed over its legs, T summed if every leg succeeded."""
    out = []
    for procedure in sorted({r.leg.procedure for r in legs}):
        rows = [r for r in legs if r.leg.procedure == procedure]
        success = len(rows) == len(LEG_SEQUENCE) and all(r.success for r in rows)
        out.append(
            ProcedureMetrics(
                procedure=procedure,
                M_mm=float(sum(r.M_mm for r in rows)),
                T_s=float(sum(r.T_s for r in rows)) if success else None,
                success=success,
                legs=len(rows),
                reseats=sum(1 for r in rows if r.reseated and r.reseat_reason != "first leg"),
            )
        )
    return out
