"""User-facing errors: one line naming the input, the problem and the fix.

A mistake the user can correct (bad YAML, unknown renderer, missing mesh, NaN vertices) raises
`UserError`; the CLI prints its message on one line and exits with status 2, no traceback.
Anything else is a bug and raises normally (asv's ``util.UserError`` does the same).

The class is defined in ``scenes.errors`` (``scenes/`` imports nothing from the harness, and its
loaders raise it) and re-exported here under the name every harness module and plugin uses.
"""
from scenes.errors import UserError

__all__ = ["UserError"]
