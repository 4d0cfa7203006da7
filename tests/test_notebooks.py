"""The evaluation notebook: committed without outputs, and it runs on the shipped checkpoint.

The notebook executes in a background job (its kernel compiles its own programs), on the CPU,
with its own parameters: the checkpoint in checkpoints/ and its default number of episodes.
"""

import json
import os
import pathlib
import sys
import textwrap

import nbformat
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "notebooks" / "evaluate_checkpoint.ipynb"

NOTEBOOK_JOB = textwrap.dedent(
    """
    import json, pathlib, sys
    import nbformat
    from nbclient import NotebookClient

    notebook_path = pathlib.Path(sys.argv[1])
    notebook = nbformat.read(notebook_path, as_version=4)
    resources = {"metadata": {"path": str(notebook_path.parent)}}
    NotebookClient(notebook, timeout=900, kernel_name="python3", resources=resources).execute()
    outputs = [output for cell in notebook.cells if cell.cell_type == "code" for output in cell.outputs]
    text = "".join(output.get("text", "") for output in outputs if output.output_type == "stream")
    images = sum("image/png" in output.get("data", {}) for output in outputs)
    errors = [output.get("ename") for output in outputs if output.output_type == "error"]
    print("RESULT " + json.dumps({"text": text, "images": images, "errors": errors}))
    """
)
BACKGROUND_JOBS = {
    "notebook": (
        [sys.executable, "-c", NOTEBOOK_JOB, str(NOTEBOOK)],
        {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT)},
    )
}


@pytest.fixture(scope="module")
def notebook_job(background_jobs):
    return background_jobs


def test_notebook_is_committed_without_outputs():
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(notebook)
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert code, "the notebook has no code"
    assert all(cell.outputs == [] and cell.execution_count is None for cell in code)


def test_notebook_parameters_point_at_a_shipped_checkpoint():
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    parameters = next(cell.source for cell in notebook.cells if cell.cell_type == "code")
    checkpoint = next(line for line in parameters.splitlines() if line.startswith("CHECKPOINT ="))
    relative = json.loads(checkpoint.split("=", 1)[1].split("#")[0].strip())
    shipped = (NOTEBOOK.parent / relative).resolve()
    assert (shipped / "policy" / "policy.json").is_file(), shipped
    assert any((shipped / name).is_file() for name in ("episodes.csv", "episodes.csv.gz")), shipped


def test_notebook_evaluates_the_checkpoint_and_draws_its_figures(notebook_job):
    result = notebook_job.result("notebook", timeout=1500)
    assert result["errors"] == []
    text = result["text"]
    assert "random policy success rate" in text
    for position in ("1", "2", "3"):
        assert any(line.split("|")[0].strip() == position for line in text.splitlines() if "|" in line), position
    # Fig. 2 (c, d) in one figure, the evaluation curve, and the final frames (Fig. 1 c).
    assert result["images"] >= 3
