"""The tour notebook runs from top to bottom: a trial, its frames, a small sweep and its plots."""

import nbformat
from nbclient import NotebookClient

from conftest import REPO


def test_tour_notebook_executes():
    notebook = nbformat.read(REPO / "notebooks" / "tour.ipynb", as_version=4)
    client = NotebookClient(notebook, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(REPO)}})
    client.execute()
    outputs = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert '"status": "ok"' in text and "trials:" in text
