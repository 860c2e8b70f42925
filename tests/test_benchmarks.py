"""The benchmarks' own rules (benchmarks/), where a sweep's table rests on them."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

from inspectfly_logs.parallel import BLAS_THREADS


@pytest.fixture
def accuracy():
    """benchmarks/accuracy.py as a module, the BLAS settings it makes at import undone."""
    before = {var: os.environ.get(var) for var in BLAS_THREADS}
    spec = importlib.util.spec_from_file_location("accuracy", Path(__file__).parents[1] / "benchmarks" / "accuracy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for var, value in before.items():
        if value is None:
            os.environ.pop(var, None)
        else:
            os.environ[var] = value
    return module


def test_a_coverage_is_marked_out_of_the_band_only_beyond_chance(accuracy):
    """29 of 29 inside (the validation's K_e) is what intervals holding the truth 97% of
    the time give 41% of the time: not a mark. 17 of 23 is not chance under 90%."""
    mark = accuracy.coverage_mark
    assert mark(29, 29) == mark(57, 57) == mark(950, 1000) == mark(26, 29) == ""
    assert mark(130, 130) == mark(990, 1000) == " ↑"
    assert mark(17, 23) == mark(880, 1000) == " ↓"
    assert mark(0, 0) == ""
    rows = [{"ci": (0.0, 1.0), "true": 0.5}] * 130
    assert accuracy._coverage(rows, "est", "ci", "true") == "1.000 (n=130) ↑"
