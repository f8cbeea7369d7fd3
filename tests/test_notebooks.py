"""Execute the notebooks at a small size."""

import pathlib

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((pathlib.Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
# a line each notebook prints only when its last section ran to the end
MARKERS = {
    "quickstart.ipynb": "max |project(X) - Y_clean| =",
    "learning_pipeline.ipynb": "exactly frontal: first order",
    "nonrigid_patches.ipynb": "crest section done",
    "real_template.ipynb": "real template section done",
}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, monkeypatch):
    monkeypatch.setenv("JAXAFFINE_NB_BATCH", "64")
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs)
    assert MARKERS[path.name] in text
    if path.name == "learning_pipeline.ipynb":
        # gradients were finite at every step (the notebook asserts it) and training ran
        assert "training cut the mean rotation error" in text and "(finite: True)" in text


def test_there_are_notebooks():
    assert NOTEBOOKS, "notebooks/*.ipynb missing"
    assert {p.name for p in NOTEBOOKS} == set(MARKERS)
