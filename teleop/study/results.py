"""The study folder: where each session's log and results go, and how it is read back.

Layout:

    STUDY_DIR/
      study.json                         {"format", "simulated", "created", "paper"}
      participant_<ID>/
        <condition>/                     manual | semi | semi-feedback
          session.jsonl                  the runtime's session log (teleop.session_log)
          results.json                   legs, procedures, M and T, the participant's model
        <condition>-2/                   a second session of the same participant and condition

Nothing is ever overwritten: a participant's second session in a condition goes to a new
numbered folder, and results.json is created exclusively. A study is either simulated or
real: `study.json` says which, every results.json repeats it, and mixing them is refused.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import pathlib
import re
from collections.abc import Sequence

CONDITIONS = ("manual", "semi", "semi-feedback")
"""The conditions: manual; semi-autonomous; semi-autonomous with the grasp pose shown at the handover."""

FORMAT = 1
PAPER_TABLE1 = {"manual": {"M_mm": 329.0, "T_s": 94.0}, "semi": {"M_mm": 136.0, "T_s": 76.0}}
"""The paper's Table 1 (means; the paper gives no spread)."""

_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,39}$")


def condition_name(mode: str, feedback: bool) -> str:
    """The condition's folder name for a mode ("manual" or "semi") and the feedback switch."""
    if mode not in ("manual", "semi"):
        raise ValueError(f"--condition: {mode!r}; choose manual or semi")
    if mode == "manual" and feedback:
        raise ValueError("--feedback: the grasp-pose feedback is shown at the handover, so only with --condition semi")
    return "semi-feedback" if feedback else mode


def check_participant_id(participant: str) -> str:
    """The participant's ID if it is a safe folder name (letters, digits, '_', '-', '.'; at most 40)."""
    if not isinstance(participant, str) or not _ID.match(participant):
        raise ValueError(
            f"--participant: {participant!r} is not a valid ID (1-40 letters, digits, '_', '-' or '.', "
            "starting with a letter or digit)"
        )
    return participant


def open_study(study_dir: str | pathlib.Path, simulated: bool) -> pathlib.Path:
    """Creates the study folder (or checks an existing one is of the same kind); returns its path.

    Raises:
        ValueError: if the folder holds a study of the other kind (simulated against real), or
            its study.json is malformed, or the path is a file.
    """
    root = pathlib.Path(study_dir)
    if root.exists() and not root.is_dir():
        raise ValueError(f"--study-dir {root}: is a file, not a folder")
    meta_path = root / "study.json"
    if meta_path.exists():
        meta = read_study_meta(root)
        if bool(meta.get("simulated")) != bool(simulated):
            kind = "simulated" if meta.get("simulated") else "real"
            raise ValueError(
                f"--study-dir {root}: holds a {kind} study; put {'simulated' if simulated else 'real'} "
                "sessions in another folder"
            )
        return root
    if root.exists() and any(p.name.startswith("participant_") for p in root.iterdir()):
        raise ValueError(f"--study-dir {root}: has participant folders but no study.json")
    root.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": FORMAT,
        "simulated": bool(simulated),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "paper": "Zhu, Zhang, Lo: Deep Reinforcement Learning Based Semi-Autonomous Control for Robotic Surgery",
    }
    try:
        with (root / "study.json").open("x", encoding="utf-8") as file:
            json.dump(meta, file, indent=2)
    except FileExistsError:  # another process created it meanwhile: check it instead
        return open_study(root, simulated)
    return root


def read_study_meta(study_dir: str | pathlib.Path) -> dict:
    """The study's study.json; FileNotFoundError / ValueError naming the file if missing or malformed."""
    path = pathlib.Path(study_dir) / "study.json"
    if not pathlib.Path(study_dir).is_dir():
        raise FileNotFoundError(f"study {study_dir}: no such folder")
    if not path.is_file():
        raise FileNotFoundError(f"study {study_dir}: no study.json (not a study folder)")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError:
        raise ValueError(f"study {path}: malformed JSON") from None
    if not isinstance(meta, dict) or "simulated" not in meta:
        raise ValueError(f"study {path}: has no 'simulated' field")
    return meta


def new_session_dir(study_dir: str | pathlib.Path, participant: str, condition: str) -> pathlib.Path:
    """A new, empty folder for a session: participant_<ID>/<condition>, or <condition>-2, -3, ... if taken."""
    check_participant_id(participant)
    if condition not in CONDITIONS:
        raise ValueError(f"condition: {condition!r}; choose one of {CONDITIONS}")
    parent = pathlib.Path(study_dir) / f"participant_{participant}"
    parent.mkdir(parents=True, exist_ok=True)
    for number in range(1, 10_000):
        path = parent / (condition if number == 1 else f"{condition}-{number}")
        try:
            path.mkdir()  # atomic: two sessions never get the same folder
        except FileExistsError:
            continue
        return path
    raise ValueError(f"participant {participant}: too many sessions in condition {condition}")


def write_results(session_dir: str | pathlib.Path, results: dict) -> pathlib.Path:
    """Writes results.json into a session folder; refuses (FileExistsError) to overwrite one."""
    path = pathlib.Path(session_dir) / "results.json"
    with path.open("x", encoding="utf-8") as file:
        json.dump(results, file, indent=2)
    return path


@dataclasses.dataclass(frozen=True)
class SessionRecord:
    """One session of a study as found on disk."""

    participant: str
    condition: str
    path: pathlib.Path
    """The session folder."""
    results: dict
    """Its results.json."""

    @property
    def log_path(self) -> pathlib.Path:
        """Its session log."""
        return self.path / "session.jsonl"


@dataclasses.dataclass(frozen=True)
class Study:
    """A study folder read back."""

    path: pathlib.Path
    simulated: bool
    meta: dict
    sessions: tuple[SessionRecord, ...]

    @property
    def label(self) -> str:
        """ "SIMULATED" for a simulated study, else "" (prefix of every artefact's title)."""
        return "SIMULATED" if self.simulated else ""

    def participants(self) -> list[str]:
        """Participant IDs, sorted."""
        return sorted({s.participant for s in self.sessions})

    def conditions(self) -> list[str]:
        """Conditions present, in `CONDITIONS` order."""
        present = {s.condition for s in self.sessions}
        return [c for c in CONDITIONS if c in present]

    def of(self, condition: str) -> list[SessionRecord]:
        """The sessions of one condition."""
        return [s for s in self.sessions if s.condition == condition]


_SESSION_DIR = re.compile(r"^(manual|semi|semi-feedback)(?:-(\d+))?$")


def load_study(study_dir: str | pathlib.Path) -> Study:
    """Reads every session of a study (folders without results.json, e.g. an interrupted session, are skipped).

    Raises:
        FileNotFoundError: no such folder, or no study.json.
        ValueError: a malformed study.json or results.json (named), or a results.json whose
            "simulated" label disagrees with the study's.
    """
    root = pathlib.Path(study_dir)
    meta = read_study_meta(root)
    simulated = bool(meta["simulated"])
    sessions = []
    for participant_dir in sorted(root.glob("participant_*")):
        if not participant_dir.is_dir():
            continue
        participant = participant_dir.name.removeprefix("participant_")
        for session_dir in sorted(participant_dir.iterdir()):
            match = _SESSION_DIR.match(session_dir.name)
            results_path = session_dir / "results.json"
            if not match or not results_path.is_file():
                continue
            try:
                results = json.loads(results_path.read_text(encoding="utf-8"))
            except json.JSONDecodeError:
                raise ValueError(f"study {results_path}: malformed JSON") from None
            if bool(results.get("simulated")) != simulated:
                raise ValueError(f"study {results_path}: its 'simulated' label disagrees with study.json")
            sessions.append(SessionRecord(participant, match.group(1), session_dir, results))
    return Study(root, simulated, meta, tuple(sessions))


def results_payload(
    *,
    participant: str,
    condition: str,
    simulated: bool,
    legs: Sequence,
    procedures: Sequence,
    repeats: int,
    policy: dict | None,
    device: str,
    extra: dict | None = None,
) -> dict:
    """The content of a session's results.json (legs and procedures as their `as_dict`/dataclass fields)."""
    import numpy as np

    done = [p for p in procedures if p.success]
    payload = {
        "format": FORMAT,
        "simulated": bool(simulated),
        "label": "SIMULATED" if simulated else "",
        "participant": participant,
        "condition": condition,
        "feedback": condition == "semi-feedback",
        "repeats": repeats,
        "device": device,
        "policy": policy,
        "finished": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "summary": {
            "procedures": len(procedures),
            "procedures_complete": len(done),
            "legs": len(legs),
            "legs_failed": sum(1 for r in legs if not r.success),
            "reseats": sum(p.reseats for p in procedures),
            "M_mm_mean": float(np.mean([p.M_mm for p in procedures])) if procedures else None,
            "T_s_mean": float(np.mean([p.T_s for p in done])) if done else None,
        },
        "procedures": [dataclasses.asdict(p) for p in procedures],
        "legs": [r.as_dict() for r in legs],
    }
    if extra:
        payload.update(extra)
    return payload
