"""How the SIMULATED Table 1 moves with the operator model's assumptions and the scene's scale.

A sweep runs the simulated study once per value of one factor, everything else held: the same
participants (each drawn as `runner.simulate_study` draws it, the swept parameter then set for
all of them), the same trial starts, the same policy. Two kinds of factor:

- **assumed operator parameters** (`ASSUMED`): the identification after the handover, its
  probe, the patience with AUTO, and the feedback's effect change only the semi-autonomous
  conditions, so the manual condition is run once and shared; the Fitts slopes and the grip
  time (values chosen inside the sources' ranges, or assumed) change both, run per value.
- **the scene's scale** (`SCENE`): the motion scaling (tool mm per controller mm) and where
  region A lies (moved along x, towards the board); both conditions are run for each value.
- **the runtime** (`RUNTIME`): the pace of the policy's approach, which changes only the
  semi-autonomous condition;
- **the apparatus** (`APPARATUS`): the depth camera's noise and latency
  (`teleop.study.apparatus`); both conditions, with Fig. 2(b)'s RMSE and the tracking error.

For each value the sweep reports Table 1's means and the reductions of M and T against
manual, and where the reduction of T (or of M) changes sign between two values: the
break-even, by linear interpolation. Results go to SWEEP_DIR/<factor>/<value>/ (study folders
that `study report` reads) and SWEEP_DIR/sweep.json.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import pathlib
import textwrap
import time
from collections.abc import Callable, Sequence

import numpy as np

from mjx_peg.dimensions import scene_dimensions
from teleop.config import AutonomyConfig, MappingConfig
from teleop.operators.participant import ParticipantParams
from teleop.study import results as results_lib
from teleop.study.apparatus import DEFAULT_APPARATUS
from teleop.study.protocol import protocol_legs
from teleop.study.report import load_study, participant_rows, reduction_pct, study_correspondence, tracking_errors
from teleop.study.results import Study
from teleop.study.runner import ParticipantJob, run_jobs

WIDTH = 80
"""Columns of the printed sweep."""
PAPER_REDUCTION_PCT = {"M": 58.7, "T": 19.1}
"""The paper's Table 1: reductions of M and T, semi-autonomous against manual."""


@dataclasses.dataclass(frozen=True)
class Factor:
    """One swept factor: its values, what it is, and which condition it changes."""

    name: str
    values: tuple[float, ...]
    unit: str
    kind: str
    """"participant" (an operator-model parameter), "apparatus" (`teleop.study.apparatus`), "scene"
    (the geometry and the mapping) or "runtime" (how the semi-autonomous runtime behaves)."""
    condition: str
    """The condition set against manual: "semi", or "semi-feedback" for the feedback's effect."""
    what: str
    manual_too: bool = False
    """A participant parameter that also changes the manual condition (run again for each value)."""

    @property
    def shared_manual(self) -> bool:
        """The manual condition does not depend on this factor: it is run once and shared."""
        return self.kind == "runtime" or (self.kind == "participant" and not self.manual_too)

    @property
    def default(self) -> float:
        """The value the study uses when this factor is not swept."""
        if self.kind == "participant":
            return float(getattr(ParticipantParams(), self.name))
        if self.kind == "apparatus":
            return float(getattr(DEFAULT_APPARATUS, self.name))
        return {"scale": MappingConfig().scale, "region_a_dx_mm": 0.0, "auto_pace": 1.0}[self.name]


ASSUMED: tuple[Factor, ...] = (
    Factor(
        "identify_base_s", (0.0, 0.6, 1.2, 1.8, 2.4), "s", "participant", "semi",
        "identification time after the handover with no orientation mismatch (no source: assumed)",
    ),
    Factor(
        "identify_per_bit_s", (0.0, 0.25, 0.5, 0.75, 1.0), "s/bit", "participant", "semi",
        "growth of the identification time per bit of roll mismatch (no source: assumed)",
    ),
    Factor(
        "probe_mm", (5.5, 7.5, 10.0, 15.0), "mm", "participant", "semi",
        "amplitude of the exploratory hand movement; above the 5 mm override threshold (assumed)",
    ),
    Factor(
        "patience_s", (1.0, 2.5, 4.5, 7.0), "s", "participant", "semi",
        "time in AUTO after which the participant takes over without a handover (assumed)",
    ),
    Factor(
        "feedback_factor", (0.15, 0.35, 0.6, 1.0), "", "participant", "semi-feedback",
        "identification time with the grasp pose shown, as a fraction of it without (assumed: "
        "the feedback condition's effect is this number)",
    ),
    Factor(
        "fitts_b_s_per_bit", (0.12, 0.22, 0.35), "s/bit", "participant", "semi",
        "Fitts' slope, over the range the sources span (the value chosen in it is assumed)", manual_too=True,
    ),
    Factor(
        "rotation_b_s_per_bit", (0.08, 0.15, 0.25), "s/bit", "participant", "semi",
        "slope of the roll's index of difficulty (its value is assumed)", manual_too=True,
    ),
    Factor(
        "grip_s", (0.18, 0.3, 0.45), "s", "participant", "semi",
        "time to close or open the grip (assumed)", manual_too=True,
    ),
)  # fmt: skip
SCENE: tuple[Factor, ...] = (
    Factor(
        "scale", (0.25, 0.5, 0.75, 1.0), "", "scene", "semi",
        "motion scaling, tool mm per controller mm (the paper does not give it; 0.5 here)",
    ),
    Factor(
        "region_a_dx_mm", (-30.0, -20.0, -10.0, 0.0, 4.0), "mm", "scene", "semi",
        "region A moved along x (negative: towards the board); the workspace ends 4 mm beyond it "
        "and the policy was trained with starts in it",
    ),
)  # fmt: skip
APPARATUS: tuple[Factor, ...] = (
    Factor(
        "position_noise_mm", (0.0, 0.3, 1.0, 2.0), "mm", "apparatus", "semi",
        "SD per axis of the depth camera's tracked tip (assumed)",
    ),
    Factor(
        "latency_s", (0.0, 0.035, 0.06), "s", "apparatus", "semi",
        "capture-to-runtime latency of the tracked tip (assumed); above about 0.065 s the runtime's "
        "0.1 s staleness limit holds the instrument",
    ),
)  # fmt: skip
RUNTIME: tuple[Factor, ...] = (
    Factor(
        "auto_pace", (0.5, 1.0, 2.0, 3.0), "", "runtime", "semi",
        "AUTO's pace as a multiple of the runtime's 50 mm/s and 120 deg/s (3: the mapping's speed limits)",
    ),
)  # fmt: skip
FACTORS: dict[str, Factor] = {f.name: f for f in ASSUMED + SCENE + APPARATUS + RUNTIME}


def value_label(value: float) -> str:
    """A value as a folder name: 1.2 -> "1.2", -30.0 -> "-30"."""
    return f"{value:g}"


def session_overrides(factor: Factor, value: float, env_config) -> dict:
    """The `SessionConfig` fields a scene or runtime factor sets (none for the others)."""
    if factor.name == "scale":
        return {"mapping": MappingConfig(scale=float(value))}
    if factor.name == "region_a_dx_mm":
        x0, y0, x1, y1 = scene_dimensions(env_config.layout).layout.region_a
        return {"tool_region_mm": (x0 + value, y0, x1 + value, y1)}
    if factor.name == "auto_pace":
        default = AutonomyConfig()
        return {
            "autonomy": dataclasses.replace(
                default,
                auto_speed_mm_s=default.auto_speed_mm_s * value,
                auto_angular_speed_deg_s=default.auto_angular_speed_deg_s * value,
            )
        }
    return {}


def run_overrides(settings: dict[str, float], env_config) -> dict:
    """`simulate_participant`'s keyword arguments that set factors to values (held or swept)."""
    params, apparatus_fields, session = {}, {}, {}
    for name, value in settings.items():
        factor = FACTORS[name]
        if factor.kind == "participant":
            params[name] = value
        elif factor.kind == "apparatus":
            apparatus_fields[name] = float(value)
        else:
            session.update(session_overrides(factor, value, env_config))
    out: dict = {}
    if params:
        out["params"] = params
    if apparatus_fields:
        out["apparatus"] = dataclasses.replace(DEFAULT_APPARATUS, **apparatus_fields)
    if session:
        out["session"] = session
    return out


def parse_values(text: str) -> tuple[float, ...]:
    """ "0,0.6,1.2" -> (0.0, 0.6, 1.2); at least two distinct finite values."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--values: {text!r} is not a comma-separated list of numbers") from None
    if len(set(values)) < 2 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"--values: {text!r}; give at least two distinct finite numbers")
    return tuple(sorted(set(values)))


def check_factor_value(factor: Factor, value: float, env_config) -> None:
    """Raises ValueError naming the factor if `value` cannot be run (before anything is written)."""
    if factor.kind == "participant":
        ParticipantParams(**{factor.name: value})
        return
    if factor.kind == "apparatus":
        dataclasses.replace(DEFAULT_APPARATUS, **{factor.name: float(value)})
        return
    from teleop.config import SessionConfig

    overrides = session_overrides(factor, value, env_config)
    SessionConfig(env=env_config, **overrides)
    if "tool_region_mm" in overrides:
        layout = scene_dimensions(env_config.layout).layout
        rx0, _, rx1, _ = overrides["tool_region_mm"]
        if rx0 < layout.workspace[0] or rx1 > layout.workspace[2]:
            raise ValueError(
                f"region_a_dx_mm: {value:g} moves region A {overrides['tool_region_mm']} out of the "
                f"workspace {layout.workspace}"
            )


# ---------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------
def run_sweep(
    sweep_dir: str | pathlib.Path,
    policy,
    factors: Sequence[Factor],
    *,
    participants: int = 2,
    repeats: int = 2,
    seed: int = 0,
    time_limit_s: float = 60.0,
    policy_path: str | pathlib.Path | None = None,
    autopilot=None,
    workers: int = 1,
    held: dict[str, float] | None = None,
    progress: Callable[[str], None] | None = print,
) -> pathlib.Path:
    """Runs the sweep into a new folder; returns the path of its sweep.json.

    `held`: factors set to other values than their defaults in every run (for example the
    identification at 0 while AUTO's pace is swept). `workers` processes share the simulated
    sessions (`runner.run_jobs`); the results do not depend on how many.

    Raises:
        ValueError: `sweep_dir` exists and is not empty, or a value cannot be run (nothing is
            written then).
    """
    root = pathlib.Path(sweep_dir)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise ValueError(f"--sweep-dir {root}: exists and is not empty; choose a new folder (nothing is overwritten)")
    if not isinstance(participants, int) or participants < 1:
        raise ValueError(f"--participants: must be at least 1, got {participants!r}")
    protocol_legs(repeats)
    if not factors:
        raise ValueError("--factor: name at least one factor")
    held = dict(held or {})
    for name, value in held.items():
        if name not in FACTORS:
            raise ValueError(f"--set {name}: not a factor; choose one of {', '.join(FACTORS)}")
        if any(f.name == name for f in factors):
            raise ValueError(f"--set {name}: it is also swept")
        check_factor_value(FACTORS[name], value, policy.env_config)
    for factor in factors:
        for value in factor.values:
            check_factor_value(factor, value, policy.env_config)
    root.mkdir(parents=True, exist_ok=True)
    env = policy.env_config
    options = dict(repeats=repeats, seed=seed, time_limit_s=time_limit_s)
    groups: list[tuple[str, pathlib.Path, tuple[str, ...], dict]] = []
    if any(f.shared_manual for f in factors):
        groups.append(("the shared manual condition", root / "manual", ("manual",), run_overrides(held, env)))
    for factor in factors:
        for value in factor.values:
            conditions = (factor.condition,) if factor.shared_manual else ("manual", factor.condition)
            overrides = run_overrides({**held, factor.name: value}, env)
            folder = root / factor.name / value_label(value)
            groups.append((f"{factor.name} = {value:g}", folder, conditions, overrides))
    jobs, remaining = [], {}
    for _, folder, conditions, overrides in groups:
        study = results_lib.open_study(folder, simulated=True)
        for number in range(participants):
            jobs.append(ParticipantJob(study, f"sim{number + 1:02d}", number, conditions, {**options, **overrides}))
            remaining[study] = remaining.get(study, 0) + 1
    labels = {folder: label for label, folder, _, _ in groups}
    start = time.perf_counter()
    if progress is not None:
        values = sum(len(f.values) for f in factors)
        progress(
            f"SIMULATED sweep into {root}: {values} values of {len(factors)} factors, {participants} participants "
            f"x {repeats} procedures each, {min(workers, len(jobs))} workers"
        )

    def done(job: ParticipantJob) -> None:
        remaining[job.study_dir] -= 1
        if remaining[job.study_dir] == 0 and progress is not None:
            progress(f"SIMULATED sweep: {labels[job.study_dir]}, {time.perf_counter() - start:.0f} s wall")

    run_jobs(jobs, policy, policy_path, autopilot=autopilot, workers=workers, progress=None, on_done=done)
    spec = {
        "simulated": True,
        "participants": participants,
        "repeats": repeats,
        "seed": seed,
        "policy": None if policy_path is None else str(policy_path),
        "factors": [dataclasses.asdict(f) for f in factors],
        "held": held,
        "workers": workers,
    }
    spec["wall_s"] = round(time.perf_counter() - start, 1)
    path = root / "sweep.json"
    path.write_text(json.dumps(spec, indent=2))
    return path


# ---------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class FactorResult:
    """Table 1's means and reductions along one factor."""

    factor: Factor
    M_manual: tuple[float, ...]
    M_other: tuple[float, ...]
    """M of `factor.condition` per value (mean over participants)."""
    T_manual: tuple[float, ...]
    T_other: tuple[float, ...]
    complete: tuple[str, ...]
    """Per value: "complete/procedures" of the condition set against manual."""
    fig2b_rmse_mm: tuple[float, ...] = ()
    """Per value: Fig. 2(b)'s RMSE (gripper against the mapped controller signal), the condition set against manual."""
    tracking_rmse_mm: tuple[float, ...] = ()
    """Per value: the apparatus's error (reported controller against the true hand), RMS, same condition."""

    def reduction(self, metric: str) -> tuple[float, ...]:
        """Reduction (%) of "M" or "T" against manual, per value."""
        manual, other = (self.M_manual, self.M_other) if metric == "M" else (self.T_manual, self.T_other)
        return tuple(reduction_pct(a, b) for a, b in zip(manual, other, strict=True))

    def break_even(self, metric: str) -> list[float]:
        """Values where the reduction of `metric` crosses zero (linear interpolation)."""
        return crossings(self.factor.values, self.reduction(metric))

    def as_dict(self) -> dict:
        """Plain JSON-able data."""
        return {
            "factor": dataclasses.asdict(self.factor),
            "default": self.factor.default,
            "M_mm": {"manual": self.M_manual, self.factor.condition: self.M_other},
            "T_s": {"manual": self.T_manual, self.factor.condition: self.T_other},
            "reduction_pct": {"M": self.reduction("M"), "T": self.reduction("T")},
            "break_even": {"M": self.break_even("M"), "T": self.break_even("T")},
            "complete": self.complete,
            "fig2b_rmse_mm": self.fig2b_rmse_mm,
            "tracking_rmse_mm": self.tracking_rmse_mm,
        }


def crossings(values: Sequence[float], levels: Sequence[float], at: float = 0.0) -> list[float]:
    """Where the piecewise-linear curve through (values, levels) crosses `at` (NaN points skipped)."""
    points = [(v, y) for v, y in zip(values, levels, strict=True) if math.isfinite(y)]
    out = []
    for (v0, y0), (v1, y1) in itertools.pairwise(points):
        if y0 == at:
            out.append(float(v0))
        elif (y0 - at) * (y1 - at) < 0:
            out.append(float(v0 + (at - y0) * (v1 - v0) / (y1 - y0)))
    if points and points[-1][1] == at:
        out.append(float(points[-1][0]))
    return out


def _means(study: Study, condition: str) -> tuple[float, float, str]:
    """(M mean, T mean over participants, "complete/procedures") of one condition in a study folder."""
    rows = [r for r in participant_rows(study) if r.condition == condition]
    if not rows:
        raise ValueError(f"sweep {study.path}: no finished {condition} sessions")
    t = [r.T_s for r in rows if math.isfinite(r.T_s)]
    complete = f"{sum(r.complete for r in rows)}/{sum(r.procedures for r in rows)}"
    return float(np.mean([r.M_mm for r in rows])), float(np.mean(t)) if t else math.nan, complete


def _rmse(study: Study, condition: str) -> tuple[float, float]:
    """(Fig. 2(b)'s pooled RMSE, the mean tracking RMSE of the apparatus) of one condition (mm)."""
    return study_correspondence(study, condition)["rmse_mm"], tracking_errors(study).get(condition, math.nan)


def read_sweep(sweep_dir: str | pathlib.Path) -> tuple[dict, list[FactorResult]]:
    """A finished sweep's spec and one `FactorResult` per factor, recomputed from the session logs."""
    root = pathlib.Path(sweep_dir)
    path = root / "sweep.json"
    if not path.is_file():
        raise ValueError(f"sweep {root}: no sweep.json (not a finished sweep folder)")
    try:
        spec = json.loads(path.read_text())
        factors = [Factor(**{**f, "values": tuple(f["values"])}) for f in spec["factors"]]
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise ValueError(f"{path}: malformed ({error})") from None
    results = []
    shared = _means(load_study(root / "manual"), "manual") if any(f.shared_manual for f in factors) else None
    for factor in factors:
        cells, rmse = [], []
        for value in factor.values:
            study = load_study(root / factor.name / value_label(value))
            manual = shared if factor.shared_manual else _means(study, "manual")
            cells.append((manual, _means(study, factor.condition)))
            rmse.append(_rmse(study, factor.condition))
        results.append(
            FactorResult(
                factor,
                M_manual=tuple(m[0] for m, _ in cells),
                M_other=tuple(o[0] for _, o in cells),
                T_manual=tuple(m[1] for m, _ in cells),
                T_other=tuple(o[1] for _, o in cells),
                complete=tuple(o[2] for _, o in cells),
                fig2b_rmse_mm=tuple(r[0] for r in rmse),
                tracking_rmse_mm=tuple(r[1] for r in rmse),
            )
        )
    return spec, results


def _break_even_text(values: list[float], unit: str) -> str:
    return ", ".join(f"{v:.3g} {unit}".strip() for v in values) if values else "none in the range"


def format_sweep(spec: dict, results: Sequence[FactorResult]) -> str:
    """The sweep's tables, one per factor, with the break-evens."""
    lines = textwrap.wrap(
        f"SIMULATED sweep: {spec['participants']} simulated participants x {spec['repeats']} procedures per "
        "value; M (mm) and T (s) per procedure, mean over participants; reductions against manual (the "
        f"paper's: M {PAPER_REDUCTION_PCT['M']} %, T {PAPER_REDUCTION_PCT['T']} %)",
        WIDTH,
    )
    if spec.get("held"):
        held = ", ".join(f"{name} = {value:g}" for name, value in spec["held"].items())
        lines += textwrap.wrap(f"held in every run, instead of the defaults: {held}", WIDTH)
    for r in results:
        f = r.factor
        unit = f" ({f.unit})" if f.unit else ""
        other = "semi+fb" if f.condition == "semi-feedback" else "semi"
        lines += ["", *textwrap.wrap(f"{f.name}{unit}, default {f.default:g}: {f.what}", WIDTH)]
        lines.append(
            f"{'value':>8} {'M manual':>9} {'M ' + other:>10} {'M red.':>7} "
            f"{'T manual':>9} {'T ' + other:>10} {'T red.':>7} {'complete':>9}"
        )
        m_red, t_red = r.reduction("M"), r.reduction("T")
        for i, value in enumerate(f.values):
            mark = "*" if math.isclose(value, f.default) else " "
            lines.append(
                f"{value:>7g}{mark} {r.M_manual[i]:>9.0f} {r.M_other[i]:>10.0f} {m_red[i]:>6.1f}% "
                f"{r.T_manual[i]:>9.1f} {r.T_other[i]:>10.1f} {t_red[i]:>6.1f}% {r.complete[i]:>9}"
            )
        lines.append(
            f"  break-even: T at {_break_even_text(r.break_even('T'), f.unit)}; "
            f"M at {_break_even_text(r.break_even('M'), f.unit)}"
        )
        if f.kind == "apparatus":
            lines += [
                f"  RMSE (mm), {other}: Fig. 2(b), the gripper against the controller signal;",
                "  tracking, the controller signal against the true hand",
                f"{'value':>8} {'Fig. 2(b)':>9} {'tracking':>10}",
            ]
            lines += [
                f"{value:>7g}{'*' if math.isclose(value, f.default) else ' '} {fig:>9.2f} {track:>10.2f}"
                for value, fig, track in zip(f.values, r.fig2b_rmse_mm, r.tracking_rmse_mm, strict=True)
            ]
    lines.append("")
    lines.append("* the default value")
    return "\n".join(lines)


def plot_sweep(results: Sequence[FactorResult], path: str | pathlib.Path) -> pathlib.Path:
    """Reductions of M and T against each factor, one panel per factor; saves a PNG."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ValueError('--plot: needs matplotlib (pip install -e ".[plots]")') from None
    columns = min(4, len(results))
    rows = math.ceil(len(results) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(max(6.0, 3.6 * columns), 0.6 + 3.0 * rows), squeeze=False)
    for ax, r in zip(axes.flat, results, strict=False):
        f = r.factor
        ax.plot(f.values, r.reduction("M"), "o-", label="M reduction")
        ax.plot(f.values, r.reduction("T"), "s-", label="T reduction")
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.axhline(PAPER_REDUCTION_PCT["M"], color="C0", linestyle=":", linewidth=1)
        ax.axhline(PAPER_REDUCTION_PCT["T"], color="C1", linestyle=":", linewidth=1)
        ax.axvline(f.default, color="grey", linestyle="--", linewidth=0.8)
        ax.set_xlabel(f"{f.name} ({f.unit})" if f.unit else f.name, fontsize=8)
        ax.set_ylabel("reduction against manual (%)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(results) :]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(
        "SIMULATED sweep: reductions of M and T against manual\n(dotted: the paper's; dashed: the default value)",
        fontsize=10,
    )
    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
