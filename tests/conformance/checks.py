"""The checks now ship with the package as ``harness.testing.checks``; this name is kept for
the tests that import their helpers from here (``assert_hits_bitwise_equal``)."""
from harness.testing.checks import *  # noqa: F401,F403
from harness.testing.checks import _hard_rays, assert_hits_bitwise_equal  # noqa: F401
