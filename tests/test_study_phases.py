"""A trial's M and T by phase (`teleop.study.phases`) on a hand-made log, against hand-computed values."""

import pytest

from teleop.session_log import trial_metrics
from teleop.study.phases import PHASES, tick_phases, trial_phases

# (mode, controller position mm, jaw command deg, ring centre mm) per tick, 0.1 s apart; the
# trial starts at t = 0 with the ring at (0, 0, 8) and ends at t = 1.2.
TICKS = [
    ("AUTO", (0, 0, 0), 30, (0, 0, 8)),  # the policy approaches; the hand is still
    ("AUTO", (0, 0, 0), 30, (0, 0, 8)),
    ("HOLD", (0, 0, 0), 30, (0, 0, 8)),  # handover
    ("MANUAL", (10, 0, 0), 30, (0, 0, 8)),  # the person moves 10 mm
    ("MANUAL", (20, 0, 0), 20, (0, 0, 8)),  # 10 mm more, and the jaws begin to close
    ("MANUAL", (20, 0, 0), 10, (0, 0, 8)),
    ("MANUAL", (20, 0, 0), 10, (0, 0, 8.5)),  # closed; the ring 0.5 mm up: still on its peg
    ("MANUAL", (20, 0, 5), 10, (20, 0, 11)),  # lifted (3 mm up); the hand rises 5 mm
    ("MANUAL", (50, 0, 5), 10, (30, 0, 11)),  # carried 30 mm
    ("MANUAL", (60, 0, 5), 10, (39, 0, 11)),  # within 3 mm of where it ends, for good
    ("MANUAL", (60, 0, 5), 30, (40, 0, 8)),  # released onto the target peg
]
EXPECTED = ["auto", "auto", "to grasp", "to grasp", "grasp", "grasp", "grasp", "carry", "carry", "place", "place"]


def records():
    out = [
        {"type": "header", "t": 0.0, "timebase": "session"},
        {"type": "trial_start", "trial": 0, "t": 0.0, "target": 2, "mode": "semi", "ring_mm": [0.0, 0.0, 8.0]},
    ]
    for i, (mode, hand, jaw, ring) in enumerate(TICKS):
        out.append(
            {
                "type": "tick",
                "trial": 0,
                "t": 0.1 * i,
                "mode": mode,
                "controller": {"position_mm": list(map(float, hand))},
                "tool": {"jaw_deg": float(jaw)},
                "ring_mm": list(map(float, ring)),
            }
        )
    out.append({"type": "trial_end", "trial": 0, "t": 1.2, "success": True})
    return out


def test_each_tick_gets_its_phase():
    ticks = [r for r in records() if r["type"] == "tick"]
    assert tick_phases(ticks, [0.0, 0.0, 8.0]) == EXPECTED


def test_m_and_t_by_phase_by_hand_and_their_sum_is_the_trials():
    split = trial_phases(records(), 0)
    assert list(split.M_mm) == list(PHASES)
    # M: 10 mm before the jaws close, 10 while they do, 5 + 30 carrying, 10 placing
    assert split.M_mm == pytest.approx({"auto": 0.0, "to grasp": 10.0, "grasp": 10.0, "carry": 35.0, "place": 10.0})
    # T: 0.1 s a tick, the last one's 0.2 s to the trial's end
    assert split.T_s == pytest.approx({"auto": 0.2, "to grasp": 0.2, "grasp": 0.3, "carry": 0.2, "place": 0.3})
    (metrics,) = trial_metrics(records())
    assert sum(split.M_mm.values()) == pytest.approx(metrics.M_mm)
    assert sum(split.T_s.values()) == pytest.approx(metrics.T_s)


def test_a_trial_that_never_lifts_the_ring_has_no_carry_or_place():
    ticks = [r for r in records() if r["type"] == "tick"][:6]
    for tick in ticks:
        tick["ring_mm"] = [0.0, 0.0, 8.0]
    assert tick_phases(ticks, [0.0, 0.0, 8.0]) == ["auto", "auto", "to grasp", "to grasp", "grasp", "grasp"]
    ticks[4]["tool"]["jaw_deg"] = ticks[5]["tool"]["jaw_deg"] = 30.0  # and the jaws never close
    assert tick_phases(ticks, [0.0, 0.0, 8.0]) == ["auto", "auto"] + ["to grasp"] * 4


def test_a_log_without_the_ring_or_the_jaws_is_named():
    ticks = [{"type": "tick", "trial": 4, "t": 0.5, "tool": {"jaw_deg": 10.0}}]
    with pytest.raises(ValueError, match=r"trial 4, tick at t = 0.5: no ring_mm or tool jaw_deg"):
        tick_phases(ticks, [0.0, 0.0, 8.0])
