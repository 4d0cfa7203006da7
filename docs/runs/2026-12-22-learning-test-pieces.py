"""The CI learning test (tests/test_train.py, LEARNING_CONFIG) with the presets' pieces, several
seeds at once, each run pinned to two cores of one host (docs/benchmarks.md, "Learning test").

    python3 docs/runs/2026-12-22-learning-test-pieces.py write DIR [VARIANT ...]  # configs and the job (all variants)
    python3 docs/runs/2026-12-22-learning-test-pieces.py run DIR     # every run, 2 cores each; DIR/results.json
"""

import dataclasses
import json
import os
import pathlib
import subprocess
import sys

SEEDS = (0, 1)


def write(folder: pathlib.Path, names: list[str]) -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
    from tests.test_train import LEARNING_CONFIG, LEARNING_JOB, PIECES_CONFIG
    from train.checkpoint import config_to_dict

    pieces = dataclasses.replace(PIECES_CONFIG, target_update="hard")  # the pieces of both presets
    variants = {
        "plain": LEARNING_CONFIG,
        "pieces": pieces,
        "pieces-no-aux": dataclasses.replace(pieces, aux_weight=0.0),
        "pieces-lr1e-3": dataclasses.replace(pieces, learning_rate=1e-3),
        "pieces-polyak": PIECES_CONFIG,  # and the cpu preset's Polyak target: the CI test's
    }
    variants = {name: variants[name] for name in names or variants}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "job.py").write_text(LEARNING_JOB)
    for name, config in variants.items():
        for seed in SEEDS:
            config_dict = config_to_dict(dataclasses.replace(config, seed=seed))
            (folder / f"{name}-seed{seed}.json").write_text(json.dumps(config_dict))


def run(folder: pathlib.Path) -> None:
    configs = sorted(folder.glob("*-seed*.json"))
    jobs = []
    for index, path in enumerate(configs):
        out = folder / path.stem
        out.mkdir(exist_ok=True)
        cores = f"{2 * index},{2 * index + 1}"
        command = ["taskset", "-c", cores, sys.executable, str(folder / "job.py"), path.read_text(), str(out)]
        log = (out / "log.txt").open("w")
        env = {**os.environ, "JAX_PLATFORMS": "cpu"}
        jobs.append((path.stem, subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env), out))
    results = {}
    for name, job, out in jobs:
        job.wait()
        lines = (out / "log.txt").read_text().splitlines()
        found = [json.loads(line[len("RESULT ") :]) for line in lines if line.startswith("RESULT ")]
        results[name] = found[0] if found else {"failed": lines[-5:]}
        print(name, json.dumps(results[name])[:300], flush=True)
    (folder / "results.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    if sys.argv[1] == "write":
        write(pathlib.Path(sys.argv[2]), sys.argv[3:])
    else:
        run(pathlib.Path(sys.argv[2]))
