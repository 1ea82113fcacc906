"""The README's closed-loop and robot-model figures, held at about 1.5x what they measure (tests/figures.py).

A bound on an error or a time is an upper one; a ratio ("times below pure impedance") is held
from below. The same measurement writes the README rows (`python -m tests.figures --write`),
and this test also fails when the README's rows no longer say what was measured.
"""

from __future__ import annotations

import pytest

from tests import figures


@pytest.mark.parametrize("figure", figures.FIGURES, ids=lambda f: f.measure.__name__)
def test_figure_within_its_pin_and_in_the_readme(figure):
    measured = figure.measure()
    pinned = {k: v for k, v in figures.PINS.items() if k in measured}
    assert pinned, f"{figure.measure.__name__}: nothing pinned"
    beyond = {k: (measured[k], bound) for k, bound in pinned.items()
              if (measured[k] < bound if k.endswith("_min") else measured[k] > bound)}
    assert beyond == {}, f"figures past their pins (measured, pin): {beyond}"
    readme = (figures.ROOT / "README.md").read_text()
    assert f"{figure.row(measured)} {figure.reproduce} |" in readme, (
        "README.md's row no longer says what was measured: run `python -m tests.figures --write`")
