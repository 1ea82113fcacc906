"""The README's closed-loop, robot-model and real-calibration figures, held at about 1.5x what they measure (tests/figures.py).

A bound on an error or a time is an upper one; a ratio ("times below pure impedance") is held
from below. The same measurement writes the README rows (`python -m tests.figures --write`),
and this test also fails when the README's rows no longer say what was measured. The sample
sessions' figures are pinned in tests/pipeline/test_demo.py, on the demo the suite runs there.
"""

from __future__ import annotations

import pytest

from tests import figures


@pytest.mark.parametrize("figure", figures.FIGURES, ids=lambda f: f.measure.__name__)
def test_figure_within_its_pin_and_in_the_readme(figure):
    figures.check(figure, figure.measure(), figures.PINS)
