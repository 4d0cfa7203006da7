"""`python3 -m train.ablation`: variants parsed as a shell would, runs summarized from their
evaluation records, and one real run of the tiny preset through the command line."""

import json
import subprocess
import sys

import pytest

from mjx_peg.usage import UsageError
from train.ablation import SUMMARY_FILE, Variant, format_table, main, parse_variant, summarize_run


def test_a_variant_is_a_name_and_shell_split_overrides():
    assert parse_variant("shift4=--config.augment-pad 4 --config.network.dueling") == Variant(
        "shift4", ("--config.augment-pad", "4", "--config.network.dueling")
    )
    assert parse_variant("preset=") == Variant("preset", ())
    assert parse_variant("quoted=--config.note 'a b'").overrides == ("--config.note", "a b")


@pytest.mark.parametrize("text", ["no-equals-sign", "=--config.seed 1", "ratio0.5=--config.replay-ratio 0.5"])
def test_a_bad_variant_name_is_refused(text):
    with pytest.raises(UsageError, match="NAME=ARGS"):
        parse_variant(text)


def test_unbalanced_quotes_are_refused():
    with pytest.raises(UsageError, match="quotation"):
        parse_variant("a=--config.note 'open")


def _record(env_steps, success, wall, looping=0.5):
    return {"env_steps": env_steps, "success_rate": success, "wall_seconds": wall, "failures_looping": looping}


def test_a_run_is_summarized_by_its_first_evaluation_at_each_target():
    evaluations = [_record(100, 0.5, 10.0), _record(200, 0.91, 20.0), _record(300, 0.85, 30.0, looping=1.0)]
    run = summarize_run(evaluations, targets=(0.8, 0.9, 0.95))
    assert run["first_at"] == {
        "0.8": {"env_steps": 200, "wall_seconds": 20.0},
        "0.9": {"env_steps": 200, "wall_seconds": 20.0},
        "0.95": None,
    }
    assert (run["best"], run["final"], run["final_env_steps"], run["looping"]) == (0.91, 0.85, 300, 1.0)


def test_the_episodes_to_a_target_are_those_ended_by_its_evaluation():
    evaluations = [_record(100, 0.5, 10.0), _record(200, 0.96, 20.0)]
    episode_steps = [40, 100, 120, 200, 200, 260]  # two end on the evaluation's own step
    run = summarize_run(evaluations, targets=(0.5, 0.95, 0.99), episode_steps=episode_steps)
    assert run["first_at"]["0.5"]["episodes"] == 2
    assert run["first_at"]["0.95"]["episodes"] == 5
    assert run["first_at"]["0.99"] is None


def test_a_run_without_evaluations_has_no_figures():
    run = summarize_run([])
    assert run["best"] is None and run["final"] is None and all(v is None for v in run["first_at"].values())


def test_the_table_has_a_row_per_variant_with_each_seed_to_a_target():
    seed0 = summarize_run([_record(1000, 0.5, 1.0), _record(2000, 0.9, 2.0)])
    seed1 = summarize_run([_record(1000, 0.8, 1.0), _record(2000, 0.7, 2.0)])
    for run in (seed0, seed1):
        run["wall_seconds"] = 50.0
    table = format_table({"variants": {"shift4": {"0": seed0, "1": seed1}}}).splitlines()
    assert table[0].split()[:4] == ["variant", "seeds", "final", "best"]
    assert table[1].split() == ["shift4", "2", "80.0%", "85.0%", "2k", "1k", "2k", "-", "-", "-", "-", "-", "50"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--out", "x", "--variant", "a=", "--variant", "a=--config.seed 1"], "two variants share a name"),
        (["--out", "x", "--variant", "a=", "--parallel", "0"], "--parallel: must be at least 1"),
        (["--out", "x", "--variant", "bad name="], "NAME=ARGS"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("train.ablation: ") and err.count("\n") == 1


def test_a_tiny_ablation_runs_trains_and_writes_its_summary(tmp_path):
    out = tmp_path / "ablation"
    completed = subprocess.run(
        [
            sys.executable,
            "-m",
            "train.ablation",
            "--preset",
            "tiny",
            "--seeds",
            "3",
            "--out",
            str(out),
            "--variant",
            # an override that leaves the compiled programs as the tiny preset's: the other tests'
            # `mjx-peg train --preset tiny` runs load them from the compile cache
            "keep1=--config.keep-checkpoints 1",
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    summary = json.loads((out / SUMMARY_FILE).read_text())
    run = summary["variants"]["keep1"]["3"]
    assert summary["overrides"] == {"keep1": ["--config.keep-checkpoints", "1"]}
    assert run["exit_status"] == 0 and run["final_env_steps"] == 64  # the tiny preset's budget
    config = json.loads((out / "keep1-seed3" / "config.json").read_text())
    assert config["seed"] == 3 and config["keep_checkpoints"] == 1
    assert len(list((out / "keep1-seed3" / "checkpoints").iterdir())) == 1
    assert completed.stdout.splitlines()[-1].startswith("keep1")
