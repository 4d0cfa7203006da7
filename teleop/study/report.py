"""The study's report: the paper's Table 1 and Fig. 2(b), computed from the session logs.

- **Table 1.** M (controller travel, mm) and T (completion time, s) per procedure (its three
  legs, 1 to 2, 2 to 3, 3 to 1), manual against semi-autonomous: the mean and standard
  deviation over participants (each participant's mean over its procedures; T over complete
  procedures only), and the reduction in % of the semi-autonomous mean against the manual one,
  next to the paper's numbers. With the feedback condition, its T and its reduction too.
- **Fig. 2(b).** The gripper's trajectory against the controller's trajectory mapped onto the
  instrument (the relative mapping re-anchored at every engagement, as the runtime does it),
  with the RMSE between them as the correspondence measure.

Everything is a pure function of the session logs (`teleop.session_log`), so a report can be
recomputed from the raw data. A simulated study says "SIMULATED" in every title and header.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from collections.abc import Sequence

import numpy as np

from teleop import rotations
from teleop.config import MappingConfig
from teleop.session_log import read_log, trial_metrics
from teleop.study.phases import PHASES, PhaseSplit, procedure_phases
from teleop.study.protocol import Leg, LegResult, ProcedureMetrics, procedure_metrics, protocol_legs
from teleop.study.resets import reset_moves
from teleop.study.results import PAPER_TABLE1, SessionRecord, Study, load_study

_TITLES = {"manual": "Manual", "semi": "Semi-autonomous", "semi-feedback": "Semi-auto. + feedback"}


# ---------------------------------------------------------------------------------------
# Legs and procedures from a log
# ---------------------------------------------------------------------------------------
def legs_from_log(records: Sequence[dict]) -> list[LegResult]:
    """The protocol's legs of a session log: M and T from its ticks, the leg from its "study_leg" records.

    A trial without a "study_leg" record (a session killed mid-leg) is taken to be the next leg
    of the protocol's sequence.
    """
    metrics = trial_metrics(records)
    legs_by_trial = {r["trial"]: r for r in records if r.get("type") == "study_leg"}
    sequence = protocol_legs(max(1, math.ceil(len(metrics) / 3)))
    out = []
    for k, m in enumerate(metrics):
        record = legs_by_trial.get(m.trial)
        leg = Leg(**record["leg"]) if record else sequence[k]
        out.append(
            LegResult(
                leg=leg,
                trial=m.trial,
                success=m.success,
                reason=record["reason"] if record else ("complete" if m.success else "incomplete"),
                T_s=m.T_s,
                M_mm=m.M_mm,
                duration_s=m.duration_s,
                decisions=record["decisions"] if record else 0,
                reseated=bool(record and record["reseated"]),
                reseat_reason=record.get("reseat_reason") if record else None,
                handover_s=record.get("handover_s") if record else None,
                override_s=record.get("override_s") if record else None,
            )
        )
    return out


def procedures_from_log(path: str | pathlib.Path) -> list[ProcedureMetrics]:
    """Per-procedure M and T of a session log."""
    return list(analyse(path).procedures)


@dataclasses.dataclass(frozen=True)
class SessionAnalysis:
    """What the report takes from one session log (`analyse`), so that each log is read once."""

    legs: tuple[LegResult, ...]
    procedures: tuple[ProcedureMetrics, ...]
    phases: tuple[tuple[ProcedureMetrics, PhaseSplit], ...]
    """Per procedure: its metrics and its M and T by phase."""
    resets: dict[int, tuple[float, float]]
    """Per trial: (controller mm, s) of the reset before it, made as a move (`teleop.study.resets`)."""
    correspondence: Correspondence
    """Fig. 2(b)'s data over all the session's MANUAL ticks."""


_ANALYSES: dict[tuple[str, int, int], SessionAnalysis] = {}


def analyse(log_path: str | pathlib.Path) -> SessionAnalysis:
    """A session log's legs, procedures, phases, resets and correspondence (kept while the file is unchanged)."""
    path = pathlib.Path(log_path)
    stat = path.stat()
    key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size)
    if key not in _ANALYSES:
        records = read_log(path)
        legs = legs_from_log(records)
        mapping = mapping_from_log(records)
        _ANALYSES[key] = SessionAnalysis(
            legs=tuple(legs),
            procedures=tuple(procedure_metrics(legs)),
            phases=tuple(procedure_phases(records, legs)),
            resets=reset_moves(records, mapping.scale, mapping.max_speed_mm_s),
            correspondence=correspondence(records),
        )
    return _ANALYSES[key]


# ---------------------------------------------------------------------------------------
# Table 1
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ParticipantRow:
    """One participant in one condition."""

    participant: str
    condition: str
    procedures: int
    complete: int
    """Procedures whose three legs all succeeded."""
    M_mm: float
    """Mean M over its procedures."""
    T_s: float
    """Mean T over its complete procedures (nan if none)."""
    reseats: int


@dataclasses.dataclass(frozen=True)
class Cell:
    """Mean and sample standard deviation of one metric over participants."""

    mean: float
    sd: float
    n: int

    def format(self, digits: int = 1) -> str:
        """ "mean ± sd" ("± n/a" with one participant)."""
        if self.n == 0 or not math.isfinite(self.mean):
            return "n/a"
        sd = f"{self.sd:.{digits}f}" if math.isfinite(self.sd) else "n/a"
        return f"{self.mean:.{digits}f} ± {sd}"


def _cell(values: Sequence[float]) -> Cell:
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return Cell(math.nan, math.nan, 0)
    sd = float(np.std(values, ddof=1)) if len(values) > 1 else math.nan
    return Cell(float(np.mean(values)), sd, len(values))


def reduction_pct(manual: float, semi: float) -> float:
    """How much lower `semi` is than `manual`, in % of `manual`."""
    return 100.0 * (manual - semi) / manual if manual and math.isfinite(manual) and math.isfinite(semi) else math.nan


def excluded_sessions(study: Study) -> list[tuple[SessionRecord, str]]:
    """The finished sessions Table 1 leaves out, each with why (a log without a complete procedure)."""
    excluded = []
    for session in study.sessions:
        if not session.log_path.is_file():
            excluded.append((session, f"no session log ({session.log_path.name} is missing)"))
        elif not procedures_from_log(session.log_path):
            excluded.append((session, f"{session.log_path} holds no complete procedure"))
    return excluded


def participant_rows(study: Study) -> list[ParticipantRow]:
    """Every participant's means per condition (all its sessions of that condition pooled)."""
    rows = []
    for participant in study.participants():
        for condition in study.conditions():
            sessions = [s for s in study.of(condition) if s.participant == participant]
            if not sessions:
                continue
            procedures = [p for s in sessions if s.log_path.is_file() for p in procedures_from_log(s.log_path)]
            if not procedures:
                continue
            done = [p.T_s for p in procedures if p.success]
            rows.append(
                ParticipantRow(
                    participant=participant,
                    condition=condition,
                    procedures=len(procedures),
                    complete=len(done),
                    M_mm=float(np.mean([p.M_mm for p in procedures])),
                    T_s=float(np.mean(done)) if done else math.nan,
                    reseats=sum(p.reseats for p in procedures),
                )
            )
    return rows


@dataclasses.dataclass(frozen=True)
class Table1:
    """The study's Table 1."""

    simulated: bool
    participants: int
    M: dict[str, Cell]
    """Per condition."""
    T: dict[str, Cell]
    rows: tuple[ParticipantRow, ...]

    def reduction(self, metric: str, condition: str = "semi", baseline: str = "manual") -> float:
        """Reduction (%) of a metric ("M" or "T") in `condition` against `baseline`."""
        cells = self.M if metric == "M" else self.T
        if condition not in cells or baseline not in cells:
            return math.nan
        return reduction_pct(cells[baseline].mean, cells[condition].mean)

    def as_dict(self) -> dict:
        """Plain JSON-able data."""
        return {
            "simulated": self.simulated,
            "participants": self.participants,
            "M_mm": {c: dataclasses.asdict(v) for c, v in self.M.items()},
            "T_s": {c: dataclasses.asdict(v) for c, v in self.T.items()},
            "reduction_pct": {
                "M_semi": self.reduction("M"),
                "T_semi": self.reduction("T"),
                "M_semi_feedback": self.reduction("M", "semi-feedback"),
                "T_semi_feedback": self.reduction("T", "semi-feedback"),
                "T_feedback_vs_semi": self.reduction("T", "semi-feedback", "semi"),
            },
            "rows": [dataclasses.asdict(r) for r in self.rows],
        }


def table1(study: Study) -> Table1:
    """Table 1 of a study: M and T per condition over participants."""
    rows = participant_rows(study)
    conditions = [c for c in study.conditions() if any(r.condition == c for r in rows)]
    return Table1(
        simulated=study.simulated,
        participants=len({r.participant for r in rows}),
        M={c: _cell([r.M_mm for r in rows if r.condition == c]) for c in conditions},
        T={c: _cell([r.T_s for r in rows if r.condition == c]) for c in conditions},
        rows=tuple(rows),
    )


def _pct(value: float) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.1f} %"


def format_table1(table: Table1, study_path: str | pathlib.Path = "") -> str:
    """Table 1 as text, with the paper's numbers beside it and the per-participant table below."""
    label = "SIMULATED " if table.simulated else ""
    who = "simulated participants (teleop.operators.participant)" if table.simulated else "participants"
    lines = [
        f"{label}user study {study_path}: {table.participants} {who}",
        f"{label}Table 1: per procedure (1->2, 2->3, 3->1); mean ± sd over participants",
        "",
    ]
    conditions = list(table.M)
    header = f"{'':6}" + "".join(f"{_TITLES[c]:>24}" for c in conditions) + f"{'Reduction':>12}"  # semi against manual
    header += f"{'Paper: manual / semi / reduction':>36}"
    lines.append(header)
    paper_reduction = {"M": 58.7, "T": 19.1}
    for metric, unit, cells in (("M", "mm", table.M), ("T", "s", table.T)):
        key = f"{metric}_{unit}" if metric == "M" else "T_s"
        row = f"{metric + ' (' + unit + ')':6}" + "".join(f"{cells[c].format():>24}" for c in conditions)
        row += f"{_pct(table.reduction(metric)):>12}"
        paper = f"{PAPER_TABLE1['manual'][key]:.0f} / {PAPER_TABLE1['semi'][key]:.0f} / {paper_reduction[metric]} %"
        lines.append(row + f"{paper:>36}")
    if "semi-feedback" in table.T:
        lines += [
            "",
            f"{label}grasp-pose feedback at the handover (the paper's future work"
            + ("; its simulated effect is the assumed feedback_factor" if table.simulated else "")
            + "): "
            f"T {table.T['semi-feedback'].format()} s with it"
            + (f", {table.T['semi'].format()} s without it" if "semi" in table.T else "")
            + f"; reduction against manual {_pct(table.reduction('T', 'semi-feedback'))}"
            + (
                f", against semi-autonomous without feedback {_pct(table.reduction('T', 'semi-feedback', 'semi'))}"
                if "semi" in table.T
                else ""
            ),
        ]
    lines += ["", f"{label}per participant (means over its procedures; T over complete ones):"]
    lines.append(f"{'participant':<14}{'condition':<16}{'M (mm)':>10}{'T (s)':>10}{'complete':>12}{'re-seated':>11}")
    for r in table.rows:
        t = "n/a" if not math.isfinite(r.T_s) else f"{r.T_s:.1f}"
        lines.append(
            f"{r.participant:<14}{r.condition:<16}{r.M_mm:>10.1f}{t:>10}{f'{r.complete}/{r.procedures}':>12}"
            f"{r.reseats:>11}"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# Table 1 with the resets as moves
# ---------------------------------------------------------------------------------------
def resets_table(study: Study) -> dict[str, dict[str, float]]:
    """Per condition: Table 1's means of M and T with each reset between legs made as a move
    (`teleop.study.resets`), and the resets' own share."""
    per_participant: dict[tuple[str, str], list[tuple[float, float | None, float, float]]] = {}
    for session in study.sessions:
        if not session.log_path.is_file():
            continue
        analysis = analyse(session.log_path)
        moves, legs = analysis.resets, analysis.legs
        for procedure in analysis.procedures:
            trials = [leg.trial for leg in legs if leg.leg.procedure == procedure.procedure]
            m = sum(moves.get(t, (0.0, 0.0))[0] for t in trials)
            t = sum(moves.get(t, (0.0, 0.0))[1] for t in trials)
            per_participant.setdefault((session.participant, session.condition), []).append(
                (procedure.M_mm + m, None if procedure.T_s is None else procedure.T_s + t, m, t)
            )
    out = {}
    for condition in study.conditions():
        rows = [v for (_, c), v in per_participant.items() if c == condition]
        if not rows:
            continue
        done = [[r for r in procedures if r[1] is not None] for procedures in rows]
        out[condition] = {
            "M_mm": float(np.mean([np.mean([r[0] for r in procedures]) for procedures in rows])),
            "T_s": float(np.mean([np.mean([r[1] for r in d]) for d in done if d])) if any(done) else math.nan,
            "reset_M_mm": float(np.mean([np.mean([r[2] for r in procedures]) for procedures in rows])),
            "reset_T_s": float(np.mean([np.mean([r[3] for r in procedures]) for procedures in rows])),
        }
    return out


def format_resets_table(table: dict[str, dict[str, float]], simulated: bool) -> str:
    """`resets_table` as text, with the reductions against manual."""
    label = "SIMULATED " if simulated else ""
    lines = [
        f"{label}Table 1 with each reset made as a move (teleop.study.resets):",
        f"{'condition':<16}{'M (mm)':>10}{'T (s)':>10}{'resets: M':>12}{'T':>8}",
    ]
    for condition, row in table.items():
        lines.append(
            f"{condition:<16}{row['M_mm']:>10.1f}{row['T_s']:>10.1f}{row['reset_M_mm']:>12.1f}{row['reset_T_s']:>8.1f}"
        )
    if "manual" in table and "semi" in table:
        m = reduction_pct(table["manual"]["M_mm"], table["semi"]["M_mm"])
        t = reduction_pct(table["manual"]["T_s"], table["semi"]["T_s"])
        lines.append(f"{'reduction':<16}{_pct(m):>10}{_pct(t):>10}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# M and T per phase
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PhaseTable:
    """Table 1's M and T split by phase (`teleop.study.phases`): per condition and phase, the
    mean over participants of each one's mean per procedure, over the procedures Table 1 uses
    (all for M, the complete ones for T), so that the phases sum to Table 1's means."""

    simulated: bool
    M: dict[str, dict[str, float]]
    """Per condition, per phase."""
    T: dict[str, dict[str, float]]

    def as_dict(self) -> dict:
        """Plain JSON-able data."""
        return {"phases": list(PHASES), "M_mm": self.M, "T_s": self.T}


def phase_table(study: Study) -> PhaseTable:
    """Table 1's M and T by phase, from the session logs."""
    means = {}  # condition -> per participant: ({phase: M}, {phase: T})
    for participant in study.participants():
        for condition in study.conditions():
            procedures = []
            for session in study.of(condition):
                if session.participant == participant and session.log_path.is_file():
                    procedures += analyse(session.log_path).phases
            if not procedures:
                continue
            done = [split for metrics, split in procedures if metrics.success]
            travel = {p: float(np.mean([split.M_mm[p] for _, split in procedures])) for p in PHASES}
            duration = {p: float(np.mean([split.T_s[p] for split in done])) if done else math.nan for p in PHASES}
            means.setdefault(condition, []).append((travel, duration))

    def over_participants(rows, index):
        return {p: _cell([row[index][p] for row in rows]).mean for p in PHASES}

    return PhaseTable(
        simulated=study.simulated,
        M={c: over_participants(rows, 0) for c, rows in means.items()},
        T={c: over_participants(rows, 1) for c, rows in means.items()},
    )


def format_phase_table(table: PhaseTable) -> str:
    """The phase table as text (80 columns)."""
    label = "SIMULATED " if table.simulated else ""
    lines = [f"{label}M (mm) and T (s) per procedure by phase, mean over participants:"]
    lines.append(f"{'condition':<16}{'':3}" + "".join(f"{p:>10}" for p in PHASES) + f"{'total':>10}")
    for condition in table.M:
        for metric, cells in (("M", table.M[condition]), ("T", table.T[condition])):
            name = condition if metric == "M" else ""
            values = [cells[p] for p in PHASES]
            row = f"{name:<16}{metric:<3}" + "".join(_number(v, metric) for v in values)
            lines.append(row + _number(sum(values), metric))
    return "\n".join(lines)


def _number(value: float, metric: str) -> str:
    if not math.isfinite(value):
        return f"{'n/a':>10}"
    return f"{value:>10.0f}" if metric == "M" else f"{value:>10.1f}"


# ---------------------------------------------------------------------------------------
# Fig. 2(b): the gripper against the mapped controller
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Correspondence:
    """How well the gripper followed the controller (both in the world frame, mm)."""

    t_s: np.ndarray
    """(n,) tick times of the MANUAL ticks used."""
    mapped_mm: np.ndarray
    """(n, 3) the controller's position through the mapping (re-anchored at each engagement)."""
    gripper_mm: np.ndarray
    """(n, 3) the measured tool tip."""
    command_mm: np.ndarray
    """(n, 3) the instrument's command (after limits and rate limits)."""
    segments: int
    """Engagements (stretches of MANUAL ticks)."""

    @property
    def rmse_mm(self) -> float:
        """Root mean square distance between the gripper and the mapped controller."""
        if len(self.t_s) == 0:
            return math.nan
        return float(np.sqrt(np.mean(np.sum((self.gripper_mm - self.mapped_mm) ** 2, axis=-1))))

    @property
    def command_rmse_mm(self) -> float:
        """The same for the command (what the limits alone change)."""
        if len(self.t_s) == 0:
            return math.nan
        return float(np.sqrt(np.mean(np.sum((self.command_mm - self.mapped_mm) ** 2, axis=-1))))

    @property
    def max_error_mm(self) -> float:
        """Largest distance between the gripper and the mapped controller."""
        if len(self.t_s) == 0:
            return math.nan
        return float(np.max(np.linalg.norm(self.gripper_mm - self.mapped_mm, axis=-1)))


def mapping_from_log(records: Sequence[dict]) -> MappingConfig:
    """The session's mapping configuration, from the log's header (defaults if it has none)."""
    header = next((r for r in records if r.get("type") == "header"), None)
    mapping = (header or {}).get("config", {}).get("mapping")
    if mapping is None:
        return MappingConfig()
    data = dict(mapping)
    for key in ("controller_to_world_wxyz", "z_range_mm"):
        if key in data:
            data[key] = tuple(data[key])
    return MappingConfig(**data)


def correspondence(records: Sequence[dict], trial: int | None = None) -> Correspondence:
    """The mapped controller against the gripper over a log's MANUAL ticks (of one trial, or all).

    At the first MANUAL tick after any other mode the runtime engages: it records the
    controller's sample of that tick and the command before it; from then on the target is
    `tool0 + scale R (p - p0)` (R: controller to world). The same anchors are rebuilt here.
    """
    mapping = mapping_from_log(records)
    frame = rotations.quat_to_matrix(mapping.controller_to_world_wxyz)  # what controller_in_world applies
    ts, mapped, gripper, command = [], [], [], []
    segments = 0
    previous_tool = None
    previous_mode = None
    anchor = None
    for record in records:
        kind = record.get("type")
        if kind == "trial_start":
            previous_tool = np.asarray(record["tool"]["position_mm"], float) if "tool" in record else None
            previous_mode, anchor = None, None
            continue
        if kind != "tick" or (trial is not None and record.get("trial") != trial):
            if kind == "tick":
                previous_tool = np.asarray(record["tool"]["position_mm"], float)
                previous_mode = record["mode"]
            continue
        controller = record.get("controller") or {}
        position = controller.get("position_mm")
        if record["mode"] == "MANUAL" and position is not None:
            hand = frame @ np.asarray(position, float)
            if previous_mode != "MANUAL" or anchor is None:
                tool0 = previous_tool if previous_tool is not None else np.asarray(record["tool"]["position_mm"])
                anchor = (hand, tool0)
                segments += 1
            ts.append(record["t"])
            mapped.append(anchor[1] + mapping.scale * (hand - anchor[0]))
            gripper.append(record["tip_mm"])
            command.append(record["tool"]["position_mm"])
        else:
            anchor = None
        previous_tool = np.asarray(record["tool"]["position_mm"], float)
        previous_mode = record["mode"]
    shape = (-1, 3)
    return Correspondence(
        t_s=np.asarray(ts, float),
        mapped_mm=np.asarray(mapped, float).reshape(shape),
        gripper_mm=np.asarray(gripper, float).reshape(shape),
        command_mm=np.asarray(command, float).reshape(shape),
        segments=segments,
    )


def study_correspondence(study: Study, condition: str | None = None) -> dict:
    """RMSE of the gripper against the mapped controller over every session (of a condition): pooled and spread."""
    per_session, squared, count = [], 0.0, 0
    for session in study.sessions:
        if (condition is not None and session.condition != condition) or not session.log_path.is_file():
            continue
        c = analyse(session.log_path).correspondence
        if len(c.t_s) == 0:
            continue
        per_session.append(c.rmse_mm)
        squared += float(np.sum((c.gripper_mm - c.mapped_mm) ** 2))
        count += len(c.t_s)
    return {
        "sessions": len(per_session),
        "ticks": count,
        "rmse_mm": math.sqrt(squared / count) if count else math.nan,
        "session_rmse_mm": dataclasses.asdict(_cell(per_session)),
    }


def tracking_errors(study: Study) -> dict[str, float]:
    """Per condition: the mean over sessions of the simulated apparatus's tracking RMSE (mm); empty without one."""
    out = {}
    for condition in study.conditions():
        values = [
            s.results["apparatus"]["tracking_rmse_mm"]
            for s in study.of(condition)
            if (s.results.get("apparatus") or {}).get("tracking_rmse_mm") is not None
        ]
        if values:
            out[condition] = float(np.mean(values))
    return out


def plot_fig2b(c: Correspondence, path: str | pathlib.Path, title: str) -> pathlib.Path:
    """Saves the gripper's (red) against the mapped controller's (blue) trajectory, as the paper's Fig. 2(b)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ValueError('--plot: needs matplotlib (pip install -e ".[plots]")') from None
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure = plt.figure(figsize=(11, 4.6))
    axes3d = figure.add_subplot(1, 2, 1, projection="3d")
    axes3d.plot(*c.mapped_mm.T, color="tab:blue", lw=3.0, alpha=0.5, label="controller (mapped)")
    axes3d.plot(*c.gripper_mm.T, color="tab:red", lw=1.0, label="gripper")
    axes3d.set_box_aspect(np.maximum(np.ptp(np.concatenate([c.mapped_mm, c.gripper_mm]), axis=0), 1.0))
    axes3d.set_xlabel("x (mm)")
    axes3d.set_ylabel("y (mm)")
    axes3d.set_zlabel("z (mm)")
    axes3d.legend(loc="upper left", fontsize=8)
    grid = figure.add_gridspec(3, 2)
    for k, name in enumerate("xyz"):
        axes = figure.add_subplot(grid[k, 1])
        axes.plot(c.t_s - c.t_s[0], c.mapped_mm[:, k], color="tab:blue", lw=3.0, alpha=0.5)
        axes.plot(c.t_s - c.t_s[0], c.gripper_mm[:, k], color="tab:red", lw=1.0)
        axes.set_ylabel(f"{name} (mm)")
        if k == 2:
            axes.set_xlabel("time in the leg (s)")
        else:
            axes.tick_params(labelbottom=False)
    figure.suptitle(f"{title}\nRMSE gripper vs mapped controller {c.rmse_mm:.2f} mm (max {c.max_error_mm:.2f} mm)")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def pick_trial(study: Study, participant: str | None = None, condition: str | None = None, leg: int = 0):
    """The session and trial to plot: a participant's (default: the first) leg in a condition (default: manual)."""
    condition = condition or ("manual" if study.of("manual") else (study.conditions() or [None])[0])
    sessions = [s for s in study.of(condition) if participant is None or s.participant == participant]
    if not sessions:
        who = f"participant {participant}" if participant else "any participant"
        raise ValueError(f"--plot: no {condition} session of {who} in {study.path}")
    session = sessions[0]
    records = read_log(session.log_path)
    trials = [r["trial"] for r in records if r.get("type") == "trial_start"]
    if not 0 <= leg < len(trials):
        raise ValueError(f"--leg: {leg} is out of range; the session has {len(trials)} legs")
    return session, records, trials[leg]


def report(study_dir: str | pathlib.Path, plot: str | pathlib.Path | None = None, **pick) -> tuple[str, dict]:
    """The report's text and data for a study folder; saves the Fig. 2(b) plot if `plot` is given."""
    study = load_study(study_dir)
    if not study.sessions:
        raise ValueError(f"study {study.path}: has no finished sessions (no results.json)")
    table = table1(study)
    text = format_table1(table, study.path)
    excluded = excluded_sessions(study)
    phases = phase_table(study)
    text += "\n\n" + format_phase_table(phases)
    with_resets = resets_table(study)
    text += "\n\n" + format_resets_table(with_resets, study.simulated)
    data = {"table1": table.as_dict(), "phases": phases.as_dict(), "with_resets": with_resets, "correspondence": {}}
    data["excluded"] = [{"session": str(s.path), "reason": why} for s, why in excluded]
    label = "SIMULATED " if study.simulated else ""
    lines = []
    if excluded:
        lines += ["", f"left out of Table 1: {len(excluded)} of {len(study.sessions)} sessions"]
        lines += [f"  participant {s.participant}, {s.condition}: {why}" for s, why in excluded]
    lines += ["", f"{label}Fig. 2(b) correspondence: RMSE of the gripper against the controller after the mapping"]
    for condition in study.conditions():
        stats = study_correspondence(study, condition)
        data["correspondence"][condition] = stats
        lines.append(
            f"  {condition:<14} {stats['rmse_mm']:.2f} mm over {stats['ticks']} MANUAL ticks "
            f"of {stats['sessions']} sessions"
        )
    tracking = tracking_errors(study)
    data["tracking_rmse_mm"] = tracking
    if tracking:
        lines += ["", f"{label}tracking: RMS error of the controller signal against the true hand (the apparatus)"]
        lines += [f"  {condition:<14} {rmse:.2f} mm" for condition, rmse in tracking.items()]
    if plot is not None:
        session, records, trial = pick_trial(study, **pick)
        c = correspondence(records, trial)
        if len(c.t_s) == 0:
            raise ValueError(f"--plot: trial {trial} of {session.log_path} has no MANUAL ticks")
        title = (
            f"{label}Fig. 2(b): participant {session.participant}, {session.condition}, trial {trial} "
            f"({'simulated participant' if study.simulated else 'participant'})"
        )
        saved = plot_fig2b(c, plot, title.strip())
        data["plot"] = {"path": str(saved), "title": title.strip(), "trial": trial}
        data["plot"].update(rmse_mm=c.rmse_mm, max_mm=c.max_error_mm)
        lines.append(f"{label}plot: {saved} (trial {trial}: RMSE {c.rmse_mm:.2f} mm, max {c.max_error_mm:.2f} mm)")
    return text + "\n" + "\n".join(lines), data
