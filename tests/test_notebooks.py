"""Execute the tutorials in their fast mode (``VHR_FAST=1``); failures propagate.

Each notebook asserts its own results, so a notebook that runs but computes nonsense fails.
"""

from __future__ import annotations

import ast
from pathlib import Path

import nbclient
import nbformat
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


def _code(nb) -> list[str]:
    return ["\n".join(line for line in c.source.splitlines() if not line.lstrip().startswith(("%", "!")))
            for c in nb.cells if c.cell_type == "code"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_asserts_and_reads_fast_mode(path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    trees = [ast.parse(src) for src in _code(nb)]
    n_assert = sum(isinstance(n, ast.Assert) for t in trees for n in ast.walk(t))
    assert n_assert >= 1, f"{path.name} asserts nothing"
    src = "\n".join(_code(nb))
    assert "VHR_FAST" in src and "PYTEST_CURRENT_TEST" not in src, f"{path.name}: fast mode must come from VHR_FAST"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path: Path, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("VHR_FAST", "1")  # the kernel inherits the environment
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))  # the notebooks' tempfile folders go with the test's
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on the first failing cell
