"""The notebooks in notebooks/: stored without outputs, importing only from manip_system (and
pydrake's StartMeshcat), and each executed top to bottom in short mode without a cell error.

Execution uses nbclient with a kernel spec made here that runs this interpreter's ipykernel, so the
notebooks see the same virtual environment as the tests. Short mode (``MANIP_SYSTEM_NOTEBOOK_SHORT=1``)
keeps all four to a few minutes on a 2-core CPU; Meshcat binds to localhost.
"""

from __future__ import annotations

import ast
import json
import sys
from pathlib import Path

import nbformat
import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
#: Every import in a notebook must come from these (the package itself, and Meshcat from Drake).
ALLOWED_IMPORTS = ("manip_system", "pydrake.geometry")
#: Wall-time limit per cell [s] (the learned full-stack episode takes about a minute here).
CELL_TIMEOUT = 420
KERNEL = "manip_system_tests"
SLOW = {"01_quickstart.ipynb", "02_demonstrations_and_training.ipynb", "04_evaluation.ipynb"}


def test_the_four_notebooks_exist() -> None:
    names = [p.name for p in NOTEBOOKS]
    assert names == ["01_quickstart.ipynb", "02_demonstrations_and_training.ipynb",
                     "03_inside_the_model.ipynb", "04_evaluation.ipynb"], names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_stored_without_outputs(path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name} cell {i} has outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_imports_only_from_manip_system(path: Path) -> None:
    nb = nbformat.read(path, as_version=4)
    modules = []
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        for node in ast.walk(ast.parse(cell.source)):
            if isinstance(node, ast.Import):
                modules += [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                modules.append(node.module or "")
            elif isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.Lambda)):
                pytest.fail(f"{path.name} defines {type(node).__name__}: logic belongs in manip_system")
    assert modules, f"{path.name} imports nothing"
    bad = [m for m in modules if not any(m == a or m.startswith(a + ".") for a in ALLOWED_IMPORTS)]
    assert not bad, f"{path.name} imports {bad}"
    assert any(m.startswith("manip_system") for m in modules)


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory) -> Path:
    """A kernel spec running this interpreter's ipykernel, found through JUPYTER_PATH."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "manip_system tests", "language": "python",
    }))
    return root


def _params():
    for p in NOTEBOOKS:
        marks = [pytest.mark.slow] if p.name in SLOW else []
        yield pytest.param(p, id=p.stem, marks=marks)


@pytest.mark.parametrize("path", list(_params()))
def test_runs_top_to_bottom_in_short_mode(path: Path, kernel_env: Path, tmp_path: Path, monkeypatch) -> None:
    from nbclient import NotebookClient

    monkeypatch.setenv("JUPYTER_PATH", str(kernel_env))
    monkeypatch.setenv("MANIP_SYSTEM_NOTEBOOK_SHORT", "1")
    monkeypatch.setenv("MANIP_SYSTEM_NOTEBOOK_DIR", str(tmp_path / "work"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path / "mpl"))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, kernel_name=KERNEL, timeout=CELL_TIMEOUT, allow_errors=False,
                            resources={"metadata": {"path": str(REPO / "notebooks")}})
    client.execute()  # raises CellExecutionError naming the cell on any error
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count is not None for c in code)
    errors = [o for c in code for o in c.outputs if o.output_type == "error"]
    assert not errors
    assert sum(bool(c.outputs) for c in code) >= 3, "the notebook showed almost nothing"
