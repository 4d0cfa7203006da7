"""Draws docs/images/training-curves.png: greedy success at each evaluation of the two shipped
checkpoints' training runs (their eval.jsonl), the shipped (best) policy circled.

    python3 docs/images/training_curves.py   # needs the `plots` extra (matplotlib)
"""

import json
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

ROOT = pathlib.Path(__file__).resolve().parents[2]
PANELS = (("ddqn-cpu", "cpu preset, 2-core CPU"), ("ddqn-gpu", "gpu preset, one H100"))


def main() -> None:
    figure, axes = plt.subplots(1, len(PANELS), figsize=(8, 2.9))
    for ax, (name, where) in zip(axes, PANELS, strict=True):
        folder = ROOT / "checkpoints" / name
        rows = [json.loads(line) for line in (folder / "eval.jsonl").read_text().splitlines() if line.strip()]
        shipped = json.loads((folder / "policy" / "policy.json").read_text())["metadata"]["epoch"]
        steps = [row["env_steps"] / 1000 for row in rows]
        success = [100 * row["success_rate"] for row in rows]
        ax.plot(steps, success, marker=".", markersize=7)
        best = [(s, r) for s, r, row in zip(steps, success, rows, strict=True) if row["epoch"] == shipped]
        if best:
            ax.plot(*zip(*best, strict=True), "o", mfc="none", markersize=9, label="shipped (best)")
            ax.legend(loc="lower right", fontsize=8)
        ax.set(title=f"checkpoints/{name}: {where}", xlabel="env steps (thousands)", ylim=(0, 100))
        ax.set_ylabel("greedy success (%)")
        ax.grid(alpha=0.3)
        ax.title.set_fontsize(10)
    figure.tight_layout()
    figure.savefig(ROOT / "docs" / "images" / "training-curves.png", dpi=100)


if __name__ == "__main__":
    main()
