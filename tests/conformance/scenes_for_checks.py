"""The check scenes now ship with the package as ``harness.testing.scenes``; this name is kept
for the tests that import them from here."""
from harness.testing.scenes import *  # noqa: F401,F403
from harness.testing.scenes import MESHES, REPO  # noqa: F401
