"""The four notebooks execute top to bottom (FAST mode, as CI runs them)."""

from pathlib import Path

import nbclient
import nbformat
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


def test_there_are_four_notebooks():
    assert [p.name for p in NOTEBOOKS] == ["01_planar_rho_star.ipynb", "02_nested_vs_simultaneous.ipynb",
                                           "03_stochastic_lqr_high_dim.ipynb", "04_your_own_plant.ipynb"]


#: The planar notebook (the ρ* ≈ 2.1 check) and the own-plant tutorial (about 30 s) run by default;
#: the other two, minutes each, with -m slow.
DEFAULT_NOTEBOOKS = ("01_planar_rho_star", "04_your_own_plant")


@pytest.mark.parametrize("path", [p if p.stem in DEFAULT_NOTEBOOKS else pytest.param(p, marks=pytest.mark.slow)
                                  for p in NOTEBOOKS], ids=lambda p: p.stem)
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    book = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(book, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError, with the cell and its traceback, if a cell fails
    for cell in book.cells:
        for out in cell.get("outputs", []):
            assert out.get("output_type") != "error"
