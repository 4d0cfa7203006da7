"""`mjx-peg train` and `mjx-peg eval`, built with tyro from the config dataclasses."""

from __future__ import annotations

import dataclasses
import sys
import typing

import tyro

from train.config import PRESETS, TrainConfig


@dataclasses.dataclass(frozen=True)
class TrainCommand:
    """Train a Double DQN policy on batched MJX envs."""

    config: TrainConfig = PRESETS["cpu"]
    """The run's configuration (start from --preset, override any field)."""
    run_dir: str | None = None
    """Folder for the run's config, logs, checkpoints and policies (None: a new
    runs/<preset>-<YYYYmmdd-HHMMSS>); an earlier run's files are never overwritten."""
    resume: bool = False
    """Continue the run in --run-dir from its latest checkpoint."""
    stop_after_epochs: int | None = None
    """Stop after this many epochs (of the run's total); the run stays resumable."""


@dataclasses.dataclass(frozen=True)
class EvalCommand:
    """Evaluate a checkpoint's greedy policy on fresh episodes."""

    checkpoint: typing.Annotated[tyro.conf.Positional[str], tyro.conf.arg(metavar="CHECKPOINT")]
    """A policy folder, or a run folder: its best_policy/ (else its policy/)."""
    episodes: int = 256
    """Fresh episodes to run (all start positions, random yaws)."""
    seed: int = 12345
    """Seed of the episodes' start states."""


def split_preset(argv: list[str], default: str = "cpu") -> tuple[str, list[str]]:
    """`--preset NAME` (or `--preset=NAME`, else `default`) taken out of `argv`: `(NAME, the
    other arguments)`, which tyro parses with the preset's config as their default. An unknown
    preset is a `UsageError`."""
    rest, preset = [], default
    i = 0
    while i < len(argv):
        if argv[i] == "--preset" and i + 1 < len(argv):
            preset = argv[i + 1]
            i += 2
            continue
        if argv[i].startswith("--preset="):
            preset = argv[i].split("=", 1)[1]
            i += 1
            continue
        rest.append(argv[i])
        i += 1
    if preset not in PRESETS:
        from mjx_peg.usage import UsageError

        raise UsageError(f"--preset: unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    return preset, rest


def parse_preset_command(command_type, argv: list[str], prog: str, summary: str, default: str = "cpu"):
    """`(preset, command)`: the dataclass `command_type` (whose `config` field is a `TrainConfig`)
    parsed from `argv`, its config starting from `--preset` (`split_preset`); its help names
    the presets. The command is None where `--help` was printed."""
    from mjx_peg.usage import parse_dataclass_args

    preset, rest = split_preset(argv, default)
    presets = ", ".join(f"{name} (default)" if name == default else name for name in PRESETS)
    command = parse_dataclass_args(
        command_type,
        rest,
        default=command_type(config=PRESETS[preset]),
        prog=prog,
        description=f"{summary}\n\nPresets (--preset NAME): {presets}.",
    )
    return preset, command


def train_main(argv: list[str]) -> int:
    """train a Double DQN policy on batched MJX envs

    `mjx-peg train [--preset cpu|gpu|gpu-sample-rich|gpu-fast|tiny] [--run-dir DIR] [--resume]
    [--config.FIELD VALUE ...]`.
    """
    from mjx_peg.usage import UsageError
    from train.run import TrainingError, run_training
    from train.run_dir import RunDirInUseError, new_run_dir

    preset, command = parse_preset_command(TrainCommand, argv, "mjx-peg train", "Train a Double DQN policy.")
    if command is None:
        return 0
    if command.resume and command.run_dir is None:
        raise UsageError("--resume: needs --run-dir, the run to continue")
    if command.stop_after_epochs is not None and command.stop_after_epochs < 1:
        raise UsageError(f"--stop-after-epochs: must be at least 1, got {command.stop_after_epochs}")
    run_dir = command.run_dir or str(new_run_dir(preset))
    configured = any(a.startswith(("--config", "--preset")) for a in argv)
    if command.resume and configured:
        _check_resume_config(command.config, run_dir)
    try:
        result = run_training(
            command.config,
            run_dir,
            resume=command.resume,
            random_baseline=True,
            stop_after_epochs=command.stop_after_epochs,
        )
    except (FileExistsError, FileNotFoundError, RunDirInUseError, MemoryError) as error:
        raise UsageError(str(error)) from None
    except TrainingError as error:
        print(f"mjx-peg train: {error}", file=sys.stderr)
        return 1
    _print_result(result)
    return 0


def _print_result(result) -> None:
    """The run's end: its final evaluation beside the random policy's, and where its policies are."""
    from train.checkpoint import POLICY_FILE
    from train.logs import format_eval_table

    print(f"\nrun {result.run_dir}: {result.epochs} epochs, {result.env_steps} env steps, {result.wall_seconds:.0f} s")
    if result.final_eval:
        episodes = result.final_eval["episodes"]
        print(f"greedy policy, final evaluation ({episodes} fresh episodes):")
        print(format_eval_table(result.final_eval))
        print(f"random policy success rate: {result.random_success:.1%} ({result.random_episodes} episodes)")
        print(f"greedy policy success rate: {result.final_eval['success_rate']:.1%} ({episodes} episodes)")
    print(f"policy: {result.run_dir / 'policy'} (the last evaluated)")
    best = result.run_dir / "best_policy" / POLICY_FILE
    if best.is_file():
        import json

        metadata = json.loads(best.read_text())["metadata"]
        print(f"best policy: {best.parent} (epoch {metadata['epoch']}, {metadata['success_rate']:.1%})")
        if result.best_regraded:
            regraded = result.best_regraded
            positions = ", ".join(
                f"{stats['success_rate']:.1%}" for stats in regraded["per_position"].values() if stats["episodes"]
            )
            print(
                f"best policy on {regraded['episodes']} fresh episodes: {regraded['success_rate']:.1%} "
                f"(by position {positions})"
            )
            if result.random_success is not None:
                print(f"random policy on the same episodes: {result.random_success:.1%}")
        print(f"evaluate it again: mjx-peg eval {result.run_dir}")


def flat_config(tree: dict, prefix: str = "") -> dict:
    """A nested config dict (`config_to_dict`, config.json) by dotted field name:
    `{"env.render.kernel": "xla", "seed": 0, ...}`."""
    flat = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(flat_config(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _check_resume_config(config: TrainConfig, run_dir: str) -> None:
    """--resume with --preset/--config.*: they must agree with the run's config.json, or the run is refused."""
    import json
    import pathlib

    from mjx_peg.usage import UsageError
    from train.checkpoint import CONFIG_FILE, config_to_dict

    path = pathlib.Path(run_dir) / CONFIG_FILE
    try:
        saved = flat_config(json.loads(path.read_text()))
    except (OSError, ValueError):
        return  # run_training names a missing or unreadable config
    asked = flat_config(json.loads(json.dumps(config_to_dict(config))))
    differ = sorted(key for key in asked if key in saved and saved[key] != asked[key])
    if differ:
        shown = ", ".join(f"{key} ({saved[key]!r} in the run, {asked[key]!r} asked)" for key in differ[:4])
        more = f" and {len(differ) - 4} more" if len(differ) > 4 else ""
        raise UsageError(
            f"--resume continues the run with its own {path}; the options change {shown}{more}. "
            "Drop them to resume, or start a new --run-dir"
        )


def eval_main(argv: list[str]) -> int:
    """evaluate a checkpoint's greedy policy

    `mjx-peg eval CHECKPOINT [--episodes N] [--seed S]`: prints the evaluation table.
    """
    from mjx_peg.usage import parse_dataclass_args
    from train.checkpoint import load_policy, policy_folder
    from train.evaluate import evaluate_policy
    from train.logs import format_eval_table

    command = parse_dataclass_args(EvalCommand, argv, prog="mjx-peg eval")
    if command is None:
        return 0
    if command.episodes <= 0:
        raise ValueError("--episodes: must be positive")
    folder = policy_folder(command.checkpoint)
    policy = load_policy(folder)
    print(f"policy: {folder}\n  {policy.describe()}", flush=True)
    evaluation = evaluate_policy(policy, episodes=command.episodes, seed=command.seed, progress=_eval_progress)
    print(f"{command.episodes} fresh episodes (seed {command.seed}):")
    print(format_eval_table(evaluation.summary))
    print(f"random policy success rate: {evaluation.random_success:.1%} ({command.episodes} episodes)")
    print(f"greedy policy success rate: {evaluation.summary['success_rate']:.1%} ({command.episodes} episodes)")
    return 0


def _eval_progress(phase: str, seconds: float | None = None) -> None:
    """One line per phase of `evaluate_policy`: its name as it starts, its seconds as it ends."""
    if seconds is None:
        print(f"{phase} ...", end=" ", flush=True)
    else:
        print(f"{seconds:.0f} s", flush=True)
