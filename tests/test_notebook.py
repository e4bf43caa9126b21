"""The worked example of docs/api.md, docs/notebooks/api_example.ipynb: it runs top to bottom
with nbclient at its tiny scale, shows its tables and its plot, and is kept in git without
outputs."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK = ROOT / "docs" / "notebooks" / "api_example.ipynb"


def test_the_notebook_is_kept_without_outputs() -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code)


def test_the_api_page_links_the_notebook() -> None:
    assert "(notebooks/api_example.ipynb)" in (ROOT / "docs" / "api.md").read_text()


@pytest.mark.slow
def test_the_notebook_runs_top_to_bottom(tmp_path: Path) -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()  # a cell that raises fails the test (CellExecutionError)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    tables = [o for o in outputs if "text/html" in o.get("data", {})]
    assert len(tables) == 3  # the run's records, the runs loaded, their mean curves
    assert any("image/png" in o.get("data", {}) for o in outputs)  # the plot
    printed = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "4 iterations" in printed and "did you mean algo.delta" in printed
    logs = sorted(p.parent.name for p in (tmp_path / "runs" / "notebook").glob("*/metrics.mcap"))
    assert logs == ["knn", "vanilla_0", "vanilla_1"]
