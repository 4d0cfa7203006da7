"""Simulated participants: an operator model from the motor-control literature, as a `Device`.

A `SimulatedParticipant` holds the handheld controller the way the model says a person does,
and drives the same runtime (`teleop.runtime.Session`) through the same device interface as
the hardware: it sees a read-only `SessionView` after every tick and answers with controller
samples. Its brain plans the instrument's moves with `mjx_peg.scripted` (grasp the wall nearest
the tip, lift, carry, place, release) and turns each planned instrument pose into a hand pose
through the inverse of the mapping (`teleop.operators.plan.PlanFollower`, shared with the
scripted operator); what makes it a *participant* is the timing and the noise:

- **Reaction time.** Before the first move of a leg, a choice reaction time from the
  Hick-Hyman law, RT = a + b log2(N + 1) over the N walls it may grasp (Hick 1952; Hyman 1953);
  after the policy's handover, a simple reaction time (about 200-250 ms: Luce 1986).
- **Movement time.** Every move lasts a Fitts' law time, MT = a + b log2(2D/W) (Fitts 1954),
  with a rotational term added for the roll, MT = a + b_t ID_t + b_r ID_r (the additive model of
  Stoelen & Akin 2010), and a trial-to-trial spread. Motion scaling changes D and W alike, so
  the index of difficulty is computed at the instrument.
- **Trajectory.** Between waypoints the hand follows a minimum-jerk profile (Flash & Hogan 1985).
- **Endpoint error.** A primary movement lands with a spread of SD = W / 4.133 (the effective
  width of MacKenzie 1992); the correction after the carry is a secondary submovement with a
  smaller spread (Meyer et al. 1988).
- **Physiological tremor.** A narrow-band 8-12 Hz oscillation of the hand (Elble & Koller 1990),
  of the order of a tenth of a millimetre, added to every sample (so it is in M, as tracking
  would see it).
- **Re-orientation after the handover.** The paper reports that after the coarse control "the
  user usually needed to identify the relative pose of the end-effector to the target by
  moving the controller slightly". Modelled as an identification phase of small exploratory
  movements (which also make the override) whose duration grows with the orientation mismatch
  between hand and instrument that the policy's roll created, t = t0 + k log2(1 + mismatch /
  10 deg), shortened by a factor when the grasp pose is shown (`teleop.study.feedback`).

In a manual leg the participant makes the whole approach itself; in a semi-autonomous leg it
keeps the hand still while the policy drives, takes over at the handover (or when its patience
runs out), identifies, and does the precision part. `PARAMETERS` lists every parameter with its
distribution and source; `draw_participant` draws one participant.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from mjx_peg import scripted as planner
from mjx_peg.dimensions import MM
from teleop import mapping as mapping_lib
from teleop.autonomy import Mode
from teleop.config import MappingConfig
from teleop.devices.base import ControllerSample, Device
from teleop.operators.plan import PlanFollower, planner_pose

EFFECTIVE_WIDTH_FACTOR = 4.133
"""We = 4.133 SD: a target of width W is hit by 96% of endpoints of SD W / 4.133 (MacKenzie 1992)."""


# ---------------------------------------------------------------------------------------
# The laws, as pure functions
# ---------------------------------------------------------------------------------------
def fitts_index(distance: float, width: float) -> float:
    """Fitts' (1954) index of difficulty log2(2D/W) in bits, floored at 0 for D below W/2."""
    if width <= 0:
        raise ValueError("width: must be positive")
    if distance <= 0:
        return 0.0
    return max(0.0, math.log2(2.0 * distance / width))


def fitts_time(distance: float, width: float, a: float, b: float) -> float:
    """Fitts' law movement time a + b log2(2D/W) (seconds for a in s and b in s/bit)."""
    return a + b * fitts_index(distance, width)


def hick_hyman_time(alternatives: int, a: float, b: float) -> float:
    """Choice reaction time a + b log2(N + 1) for N equally likely alternatives (Hick 1952; Hyman 1953)."""
    if alternatives < 1:
        raise ValueError("alternatives: must be at least 1")
    return a + b * math.log2(alternatives + 1)


def min_jerk(s):
    """Position profile of a minimum-jerk move (Flash & Hogan 1985): 10 s^3 - 15 s^4 + 6 s^5, s in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 + s * (-15.0 + 6.0 * s))


def min_jerk_velocity(s):
    """d/ds of `min_jerk`: 30 s^2 (1 - s)^2; its peak, at s = 1/2, is 1.875 times the mean."""
    s = np.clip(s, 0.0, 1.0)
    return 30.0 * s**2 * (1.0 - s) ** 2


def identification_time(mismatch_deg: float, base_s: float, per_bit_s: float, feedback_factor: float = 1.0) -> float:
    """Duration of the post-handover re-orientation: (t0 + k log2(1 + mismatch / 10 deg)) * factor.

    Args:
        mismatch_deg: rotation between the hand and the instrument that the policy made (the
            hand kept still while the instrument rolled), in [0, 180].
        base_s: t0, the time to identify the pose with no mismatch.
        per_bit_s: k, seconds per bit of mismatch.
        feedback_factor: 1 without visual feedback; below 1 with the grasp pose overlaid.
    """
    bits = math.log2(1.0 + abs(mismatch_deg) / 10.0)
    return (base_s + per_bit_s * bits) * feedback_factor


class Tremor:
    """Physiological tremor of the hand: a narrow-band oscillation, a deterministic function of time.

    Each axis is a sum of `components` sinusoids whose frequencies are drawn around the
    participant's tremor frequency (spread `bandwidth_hz`) with random phases, scaled so the
    axis has the given RMS amplitude. Being a function of time, it can be sampled at any rate.
    """

    def __init__(
        self,
        frequency_hz: float,
        rms_mm: float,
        rng: np.random.Generator,
        components: int = 12,
        bandwidth_hz: float = 0.6,
    ):
        self.frequency_hz = float(frequency_hz)
        self.rms_mm = float(rms_mm)
        self._freq = rng.normal(frequency_hz, bandwidth_hz, size=(3, components))  # (axis, component)
        self._phase = rng.uniform(0.0, 2.0 * math.pi, size=(3, components))
        weights = rng.uniform(0.5, 1.0, size=(3, components))
        # The RMS of sum_k A_k sin(.) is sqrt(sum_k A_k^2 / 2).
        self._amp = weights * (rms_mm / np.sqrt(0.5 * np.sum(weights**2, axis=1, keepdims=True)))

    def __call__(self, t_s):
        """(3,) displacement at time `t_s` (or (n, 3) for an array of times), mm."""
        t = np.asarray(t_s, float)
        angles = 2.0 * math.pi * self._freq[None] * t.reshape(-1, 1, 1) + self._phase[None]  # (n, 3, K)
        values = np.sum(self._amp[None] * np.sin(angles), axis=-1)  # (n, 3)
        return values[0] if t.ndim == 0 else values


# ---------------------------------------------------------------------------------------
# Parameters, their distributions and their sources
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Parameter:
    """One parameter of the operator model: how it is drawn per participant, and why."""

    name: str
    mean: float
    sd: float
    low: float
    high: float
    unit: str
    source: str

    def draw(self, rng: np.random.Generator) -> float:
        """A value from the normal distribution (mean, sd) truncated to [low, high] (by rejection)."""
        if self.sd == 0:
            return self.mean
        for _ in range(1000):
            value = rng.normal(self.mean, self.sd)
            if self.low <= value <= self.high:
                return float(value)
        return float(np.clip(self.mean, self.low, self.high))


PARAMETERS: tuple[Parameter, ...] = (
    Parameter(
        "simple_rt_s", 0.23, 0.03, 0.16, 0.35, "s",
        "simple visual reaction time, about 200-250 ms (Luce 1986, Response Times)",
    ),
    Parameter(
        "hick_b_s_per_bit", 0.15, 0.03, 0.08, 0.25, "s/bit",
        "Hick-Hyman slope: Hick (1952) about 150 ms/bit; Hyman (1953); intercept = simple_rt_s",
    ),
    Parameter(
        "fitts_a_s", 0.15, 0.05, 0.0, 0.3, "s",
        "Fitts intercept; 0-0.3 s across hand-pointing studies (MacKenzie 1992 review)",
    ),
    Parameter(
        "fitts_b_s_per_bit", 0.22, 0.04, 0.12, 0.35, "s/bit",
        "Fitts slope: about 0.1 s/bit for direct hand pointing (Fitts 1954), higher with a tool "
        "under image guidance and telemanipulation (laparoscopic Fitts tasks, BioMed Res. Int. "
        "2013:349825; Batmaz et al. 2016); assumed 0.22",
    ),
    Parameter(
        "rotation_b_s_per_bit", 0.15, 0.03, 0.08, 0.25, "s/bit",
        "slope of the rotational index of difficulty, additive with the translational one "
        "(Stoelen & Akin 2010, Human Factors 52:63); assumed value",
    ),
    Parameter(
        "movement_time_cv", 0.12, 0.02, 0.05, 0.2, "",
        "trial-to-trial coefficient of variation of movement and reaction times (about 10-15%)",
    ),
    Parameter(
        "dwell_s", 0.22, 0.04, 0.12, 0.35, "s",
        "pause to confirm arrival visually: one visual feedback loop, 190-260 ms (Keele & Posner 1968)",
    ),
    Parameter(
        "grip_s", 0.3, 0.05, 0.18, 0.45, "s",
        "time to close or open the grip; assumed (about one reaction time plus the squeeze)",
    ),
    Parameter(
        "tremor_hz", 10.0, 1.0, 8.0, 12.0, "Hz",
        "physiological tremor peak frequency 8-12 Hz (Elble & Koller 1990; Lakie et al. 2015)",
    ),
    Parameter(
        "tremor_rms_mm", 0.07, 0.02, 0.03, 0.15, "mm",
        "tremor RMS per axis at the hand, of the order of 0.1 mm (0.1-0.5 mm peak to peak; "
        "Elble & Koller 1990; Riviere, Rader & Thakor 1998, IEEE TBME 45:839)",
    ),
    Parameter(
        "patience_s", 4.5, 1.0, 2.5, 7.0, "s",
        "semi-autonomous: take over after this long if the policy has not handed over; assumed",
    ),
    Parameter(
        "identify_base_s", 1.2, 0.3, 0.5, 2.0, "s",
        "post-handover identification of the relative pose (the paper's Discussion); assumed",
    ),
    Parameter(
        "identify_per_bit_s", 0.5, 0.15, 0.15, 0.9, "s/bit",
        "growth of the identification time with the hand-instrument orientation mismatch; assumed",
    ),
    Parameter(
        "probe_mm", 7.5, 1.0, 6.0, 10.0, "mm",
        "amplitude of the exploratory hand movement ('moving the controller slightly'); assumed",
    ),
    Parameter(
        "feedback_factor", 0.35, 0.1, 0.15, 0.6, "",
        "identification time with the grasp pose overlaid, as a fraction of it without; assumed "
        "(no measurement yet: the with/without-feedback difference is this assumption's consequence)",
    ),
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class ParticipantParams:
    """One simulated participant's parameters (see `PARAMETERS` for distributions and sources)."""

    simple_rt_s: float = 0.23
    """Simple reaction time (the handover)."""
    hick_b_s_per_bit: float = 0.15
    """Hick-Hyman slope (the choice of a wall at a leg's start); the intercept is `simple_rt_s`."""
    fitts_a_s: float = 0.15
    """Fitts' law intercept."""
    fitts_b_s_per_bit: float = 0.22
    """Fitts' law slope (translation)."""
    rotation_b_s_per_bit: float = 0.15
    """Slope of the rotational index of difficulty."""
    movement_time_cv: float = 0.12
    """Coefficient of variation of each movement's duration and each reaction time."""
    dwell_s: float = 0.22
    """Pause after each arrival."""
    grip_s: float = 0.3
    """Time to close or open the jaws."""
    tremor_hz: float = 10.0
    """Tremor peak frequency."""
    tremor_rms_mm: float = 0.07
    """Tremor RMS per axis at the hand."""
    patience_s: float = 4.5
    """Semi-autonomous: take over after this long in AUTO without a handover."""
    identify_base_s: float = 1.2
    """Identification time with no orientation mismatch."""
    identify_per_bit_s: float = 0.5
    """Identification time per bit of mismatch."""
    probe_mm: float = 7.5
    """Amplitude of the exploratory hand movement after the handover."""
    feedback_factor: float = 0.35
    """Identification time with the grasp pose overlaid, relative to without it."""

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{field.name}: must be finite and non-negative, got {value}")
        for name in ("simple_rt_s", "fitts_b_s_per_bit", "patience_s", "dwell_s", "grip_s", "tremor_hz"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be positive")
        if self.probe_mm <= 5.0:
            raise ValueError("probe_mm: must exceed the 5 mm override threshold")
        if not 0 < self.feedback_factor <= 1:
            raise ValueError("feedback_factor: must be in (0, 1]")


def draw_participant(rng: np.random.Generator) -> ParticipantParams:
    """One participant's parameters, each drawn from its distribution in `PARAMETERS`."""
    return ParticipantParams(**{p.name: p.draw(rng) for p in PARAMETERS})


def parameter_table() -> str:
    """`PARAMETERS` as a Markdown table (name, distribution, unit, source)."""
    lines = ["| parameter | mean ± sd [range] | unit | source |", "| --- | --- | --- | --- |"]
    for p in PARAMETERS:
        lines.append(f"| `{p.name}` | {p.mean:g} ± {p.sd:g} [{p.low:g}, {p.high:g}] | {p.unit} | {p.source} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
# Timing of planned moves
# ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class TaskWidths:
    """Target widths (W of Fitts' law) at the instrument, mm and degrees."""

    precise_mm: float = 4.0
    """Grasping a wall and placing the ring: the jaws' clearance either side of the wall."""
    place_mm: float = 8.0
    """Bringing the ring over the peg: twice the clearance between the peg and the hole."""
    coarse_mm: float = 10.0
    """Lifts and retracts: only roughly aimed."""
    roll_deg: float = 10.0
    """Roll tolerance of a grasp (twice the coarse goal's 5 degrees)."""


def retime(
    waypoints: Sequence[planner.Waypoint],
    start: tuple[np.ndarray, float],
    params: ParticipantParams,
    width_mm: float,
    rng: np.random.Generator,
    widths: TaskWidths = TaskWidths(),
    max_speed_mm_s: float = 150.0,
) -> list[planner.Waypoint]:
    """The planner's waypoints with human durations: Fitts' law for moves, dwell and grip times.

    A waypoint equal to the previous one is a dwell (`dwell_s`); one that only changes the
    jaws is a grip (`grip_s`); any other is an aimed movement whose time is
    `fitts_a + fitts_b ID_t + rotation_b ID_r`, ID_t with W = `width_mm` (upward moves:
    the coarse width), ID_r with the roll tolerance. Each duration is spread by
    `movement_time_cv` and kept long enough for the mapping's speed limit at the minimum-jerk
    peak speed (1.875 times the mean).
    """
    out, previous = [], (np.asarray(start[0], float), float(start[1]))
    for w in waypoints:
        pose = np.asarray(w.pose, float)
        delta = pose - previous[0]
        distance_mm = float(np.linalg.norm(delta[:3])) / MM
        roll_deg = abs(math.degrees(delta[3]))
        jaw_change = abs(w.jaw - previous[1]) > 1e-9
        spread = max(0.2, rng.lognormal(0.0, params.movement_time_cv))
        if distance_mm < 1e-6 and roll_deg < 1e-6:
            duration = (params.grip_s if jaw_change else params.dwell_s) * spread
        else:
            width = widths.coarse_mm if delta[2] > 0.5 * np.linalg.norm(delta[:3]) else width_mm
            duration = spread * (
                params.fitts_a_s
                + params.fitts_b_s_per_bit * fitts_index(distance_mm, width)
                + params.rotation_b_s_per_bit * fitts_index(roll_deg, widths.roll_deg)
            )
            duration = max(duration, 1.875 * distance_mm / (0.9 * max_speed_mm_s), 0.1)
        out.append(planner.Waypoint(pose, float(w.jaw), float(duration)))
        previous = (pose, float(w.jaw))
    return out


# ---------------------------------------------------------------------------------------
# The participant
# ---------------------------------------------------------------------------------------
class SimulatedParticipant(PlanFollower, Device):
    """A simulated person holding the handheld controller (see the module's docstring).

    Args:
        geometry: the scene's static geometry (`mjx_peg.geometry.SceneGeometry.from_model`).
        params: the participant's parameters (`draw_participant`).
        mapping: the session's mapping config (the participant inverts it).
        feedback: the grasp pose is overlaid at the handover (shortens the identification).
        clock: the clock that stamps its samples (the session's `SimulatedClock` headless).
        seed: seed of its movement-to-movement variability and its tremor.
        max_attempts: grasps (and placements) tried before giving up on a leg.

    Attributes:
        phases: per trial, the (session time, phase) of each phase it entered, for the results.
    """

    name = "simulated participant"

    def __init__(
        self,
        geometry: planner.SceneGeometry,
        params: ParticipantParams | None = None,
        mapping: MappingConfig | None = None,
        *,
        feedback: bool = False,
        clock: Callable[[], float] = time.monotonic,
        seed: int = 0,
        max_attempts: int = 3,
        widths: TaskWidths = TaskWidths(),
    ):
        mapping = mapping if mapping is not None else MappingConfig()
        super().__init__(geometry, mapping, max_attempts=max_attempts, give_up_phase="gave up", settle_s=0.5)
        self.params = params if params is not None else ParticipantParams()
        self.feedback = bool(feedback)
        self.clock = clock
        self.widths = widths
        self._rng = np.random.default_rng(seed)
        self.tremor = Tremor(self.params.tremor_hz, self.params.tremor_rms_mm, self._rng)
        self._transfer = planner.TransferConfig(wall_choice="nearest", grasp_jitter_mm=0.0)
        self._position = np.array([0.0, 0.0, 200.0])
        self._quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._grip = mapping_lib.jaw_to_grip(self.mapping, self._transfer.jaw_open_deg)
        self._last_sample: ControllerSample | None = None
        self.phases: dict[int, list[tuple[float, str]]] = {}
        self.identification_s: dict[int, float] = {}
        """Per trial: the identification phase's planned duration (semi-autonomous legs)."""
        self._trial = None
        self._reset_trial(None, 0.0, None)

    # ----------------------------------------------------------------------------------
    def latest(self) -> ControllerSample:
        """The hand's current pose with its tremor, stamped now."""
        now = self.clock()
        sample = ControllerSample(
            timestamp_s=now,
            position_mm=self._position + self.tremor(now),
            orientation_wxyz=self._quat.copy(),
            grip=self._grip,
        )
        self._last_sample = sample
        return sample

    def _reset_trial(self, trial, t_s: float, view) -> None:
        self._trial = trial
        self._trial_start_s = t_s
        self._reset_plan()
        self._last_mode: Mode | None = None
        self._last_t = t_s
        self._start_roll = None if view is None else float(view.command.angles_deg[0])
        self._semi = view is not None and view.mode is not Mode.MANUAL
        self._wait_s = 0.0
        self.phase = "idle"
        if view is not None:
            if self._semi:
                self._set_phase("watch", t_s)
            else:
                alternatives = len(self.geometry.wall_midpoints)
                rt = hick_hyman_time(alternatives, self.params.simple_rt_s, self.params.hick_b_s_per_bit)
                self._wait_s = rt * self._spread()
                self._set_phase("perceive", t_s)

    def _spread(self) -> float:
        """A trial-to-trial factor on a duration: lognormal with the participant's coefficient of variation."""
        return max(0.3, float(self._rng.lognormal(0.0, self.params.movement_time_cv)))

    def _set_phase(self, phase: str, t_s: float) -> None:
        self.phase = phase
        self._phase_start_s = t_s
        if self._trial is not None:
            self.phases.setdefault(self._trial, []).append((round(t_s, 4), phase))

    # ----------------------------------------------------------------------------------
    def observe(self, view) -> None:
        """Sees the session after a tick (a `teleop.runtime.SessionView`) and moves the hand."""
        if view.trial != self._trial:
            self._reset_trial(view.trial, view.t_s, view)
        dt = max(0.0, view.t_s - self._last_t)
        self._last_t = view.t_s
        mode = view.mode
        engaged_now = mode is Mode.MANUAL and self._last_mode is not Mode.MANUAL
        self._last_mode = mode
        if engaged_now:
            # The session has just recorded the sample it read this tick and the command: so does the hand.
            sample = self._last_sample
            position = sample.position_mm if sample is not None else self._position
            self._anchor = mapping_lib.engage(self.mapping, position, self._quat, view.command)
            if self.phase == "perceive" and not self._semi:
                pass  # the manual leg's first engagement: the reaction time runs on
        elapsed = view.t_s - self._phase_start_s

        if self.phase == "watch":
            waiting = mode is Mode.HOLD and view.hold_reason in ("handover", "auto looping", "auto gave up", "start")
            impatient = mode is Mode.AUTO and view.t_s - self._trial_start_s >= self.params.patience_s
            if waiting or impatient:
                self._wait_s = self.params.simple_rt_s * self._spread()
                self._mismatch_deg = self._roll_mismatch(view)
                self._set_phase("react", view.t_s)
        elif self.phase == "react":
            if elapsed >= self._wait_s:
                self._start_probe(view)
        elif self.phase == "probe":
            self._probe(view, elapsed)
        elif self.phase == "perceive":
            if elapsed >= self._wait_s and mode is Mode.MANUAL and self._anchor is not None:
                self._start_grasp(view, primary=True)
        elif self.phase in self.PLAN_PHASES and mode is Mode.MANUAL:
            self.follow_plan(view, dt)

    def _roll_mismatch(self, view) -> float:
        """How far the policy rolled the instrument while the hand kept still (degrees, in [0, 180])."""
        if self._start_roll is None:
            return 0.0
        change = (float(view.command.angles_deg[0]) - self._start_roll + 180.0) % 360.0 - 180.0
        return abs(change)

    # --- the post-handover identification ----------------------------------------------
    def _start_probe(self, view) -> None:
        factor = self.params.feedback_factor if self.feedback else 1.0
        duration = identification_time(
            self._mismatch_deg, self.params.identify_base_s, self.params.identify_per_bit_s, factor
        )
        self._probe_s = max(0.4, duration * self._spread())
        self.identification_s[self._trial] = self._probe_s
        angle = self._rng.uniform(0.0, 2.0 * math.pi)
        self._probe_direction = np.array([math.cos(angle), math.sin(angle), 0.0])
        self._probe_origin = self._position.copy()
        self._probe_cycles = max(1, round(self._probe_s / 0.8))
        self._set_phase("probe", view.t_s)

    def _probe(self, view, elapsed: float) -> None:
        """Small out-and-back movements (minimum jerk) of the hand: they override and show the pose."""
        if elapsed >= self._probe_s:
            self._position = self._probe_origin.copy()
            if view.mode is Mode.MANUAL and self._anchor is not None:
                self._start_grasp(view, primary=True)
                return
            # Not yet overridden (a very short probe): one more deliberate move.
            self._probe_s += 0.8
            self._probe_cycles += 1
        period = self._probe_s / self._probe_cycles
        phase = (elapsed % period) / period  # 0..1 within a cycle: out (0-0.5), back (0.5-1)
        s = min_jerk(2.0 * phase) if phase < 0.5 else 1.0 - min_jerk(2.0 * phase - 1.0)
        self._position = self._probe_origin + self.params.probe_mm * float(s) * self._probe_direction

    # --- the precision part -------------------------------------------------------------
    def _start_grasp(self, view, primary: bool) -> None:
        g = self.geometry
        ring_pos, ring_mat = view.ring_mm * MM, view.ring_rotation
        midpoints, _ = planner.wall_grasp_points(g, ring_pos, ring_mat)
        wall = int(np.argmin(np.linalg.norm(midpoints[:, :2] - view.tip_mm[:2] * MM, axis=-1)))
        # Endpoint error of the aimed reach: across and along the wall, SD = W / 4.133.
        error = self._rng.normal(0.0, self.widths.precise_mm / EFFECTIVE_WIDTH_FACTOR, size=2)
        if not primary:
            error *= 0.5
        aimed = ring_pos + np.array([*error * MM, 0.0])
        start = planner_pose(view.command)
        waypoints, self._drop = planner.plan_grasp(g, self._transfer, start, aimed, ring_mat, wall)
        self._attempts += 1
        self._plan("grasp", waypoints, view, self.widths.precise_mm)

    def _start_carry(self, view, phase: str) -> None:
        offset = (view.ring_mm[:2] - view.tip_mm[:2]) * MM
        sd = self.widths.place_mm / EFFECTIVE_WIDTH_FACTOR
        if phase == "recarry":
            sd *= 0.3  # the corrective submovement, visually guided
        destination = view.target_peg_mm * MM + self._rng.normal(0.0, sd, size=2) * MM
        start = planner_pose(view.command)
        waypoints = planner.plan_carry(self.geometry, self._transfer, start, offset, destination, self._drop)
        self._plan(phase, waypoints, view, self.widths.place_mm)

    def _start_release(self, view) -> None:
        offset = (view.ring_mm[:2] - view.tip_mm[:2]) * MM
        start = planner_pose(view.command)
        destination = view.target_peg_mm * MM
        waypoints = planner.plan_release(self.geometry, self._transfer, start, offset, destination, self._drop)
        self._plan("release", waypoints, view, self.widths.precise_mm)

    def _plan(self, phase: str, waypoints, view, width_mm: float) -> None:
        start = planner_pose(view.command)
        timed = retime(waypoints, start, self.params, width_mm, self._rng, self.widths, self.mapping.max_speed_mm_s)
        self._trajectory = planner.Trajectory(*start, timed)
        self._plan_time = 0.0
        self._set_phase(phase, view.t_s)
