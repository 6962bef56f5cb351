"""Executes every notebook under notebooks/ in small mode; a failing cell fails the test."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

REPO_ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS_DIR = REPO_ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOKS_DIR.glob("*.ipynb"))
CELL_TIMEOUT_S = 600


def test_notebooks_exist():
    # An empty parameter list would make pytest skip the test below silently.
    assert NOTEBOOKS, f"no notebooks found in {NOTEBOOKS_DIR}"


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_committed_notebook_carries_its_outputs_and_no_error(notebook: Path):
    # A reader on the repository page sees the figures without running anything
    # (notebooks/execute.py saves them), and never a traceback.
    nb = nbformat.read(notebook, as_version=4)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert outputs, f"{notebook.name} is committed without outputs: run python notebooks/execute.py {notebook.name}"
    errors = [o for o in outputs if o.get("output_type") == "error"]
    assert not errors, f"{notebook.name} carries the output of a failing cell: {errors[0].get('ename')}"
    record = nb.cells[0]
    assert "run-record" in record.get("metadata", {}).get("tags", []), \
        f"{notebook.name}: the first cell must say where its outputs came from (notebooks/execute.py writes it)"


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(notebook: Path, monkeypatch: pytest.MonkeyPatch):
    # The kernel inherits this process's environment (and so its door_rl): small mode.
    monkeypatch.setenv("DOOR_RL_SMALL", "1")

    nb = nbformat.read(notebook, as_version=4)
    # A cell stuck until the timeout leaves no trace of where: 30 s before the timeout would end a
    # notebook stuck from its start (every notebook takes far less in small mode), the kernel
    # writes every thread's Python stack to its stderr, which pytest captures and shows on failure.
    nb.cells.insert(0, nbformat.v4.new_code_cell(
        f"import faulthandler, sys\nfaulthandler.dump_traceback_later({CELL_TIMEOUT_S - 30}, file=sys.__stderr__)"))
    client = NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOKS_DIR)}},
    )
    client.execute()  # raises nbclient.exceptions.CellExecutionError on a failing cell
