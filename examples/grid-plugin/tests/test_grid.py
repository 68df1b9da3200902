"""The plugin's own test: raybench's conformance suite on it, through ``check_renderer``."""
import pytest

from harness.testing import check_renderer
from raybench_grid import UniformGrid


@pytest.mark.parametrize("params", [{}, {"density": 0.5, "max_cells": 8}])
def test_uniform_grid_passes_the_raybench_conformance_suite(params):
    results = check_renderer(UniformGrid, params)  # raises AssertionError naming any failed check
    assert {r.verdict for r in results} <= {"pass", "skip"}
    # The grid declares counters, so their check ran; it does not declare watertightness.
    verdicts = {r.check: r.verdict for r in results}
    assert verdicts["check_counters_shape"] == "pass"
    assert verdicts["check_edges_and_vertices_watertight"] == "skip"


def test_a_bad_parameter_is_a_one_line_user_error():
    from harness.errors import UserError

    with pytest.raises(UserError, match=r"grid: parameter density: expected number in \[0.01, 100\], got 0"):
        UniformGrid(density=0)
