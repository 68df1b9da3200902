"""The plugin's own tests: raybench's conformance suite on it, one pytest item per check.

``parametrize_with_checks`` makes an item of every check variant for each parameter set, named
``grid-check_rays_not_mutated``, ``grid(density=0.5, max_cells=8)-check_counters_shape`` and so
on: a broken rule is one failing item whose message names it. The grid declares counters, so
their check runs; it does not declare watertightness, so that check is a skip with the reason.
"""
import pytest

from harness.testing import parametrize_with_checks
from raybench_grid import UniformGrid


@parametrize_with_checks([UniformGrid, (UniformGrid, {"density": 0.5, "max_cells": 8})])
def test_uniform_grid_passes_the_raybench_conformance_suite(renderer, check):
    check(renderer)


def test_a_bad_parameter_is_a_one_line_user_error():
    from harness.errors import UserError

    with pytest.raises(UserError, match=r"grid: parameter density: expected number in \[0.01, 100\], got 0"):
        UniformGrid(density=0)
