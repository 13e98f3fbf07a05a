"""The notebooks stay reviewable: outputs stripped and each paired with its jupytext script."""

import json
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_outputs_are_stripped(path: Path) -> None:
    cells = json.loads(path.read_text())["cells"]
    for cell in cells:
        if cell["cell_type"] == "code":
            assert cell.get("outputs", []) == [], (
                f"{path.name}: run `make notebooks` / strip outputs"
            )
            assert cell.get("execution_count") is None


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_has_a_jupytext_twin_with_the_same_code(path: Path) -> None:
    twin = path.with_suffix(".py")
    assert twin.exists(), f"{path.name}: missing jupytext twin {twin.name}"
    code = [
        "".join(c["source"]).strip()
        for c in json.loads(path.read_text())["cells"]
        if c["cell_type"] == "code"
    ]
    text = twin.read_text()
    for block in code:
        assert block in text, f"{path.name} and {twin.name} differ: run `make notebooks`"


def test_there_are_notebooks() -> None:
    assert len(NOTEBOOKS) >= 1
