"""User-facing errors: one line naming the input, the problem and the fix.

A mistake the user can correct (bad YAML, unknown renderer, missing mesh, NaN vertices) raises
`UserError`; the CLI prints its message on one line and exits with status 2, no traceback.
Anything else is a bug and raises normally (asv's ``util.UserError`` does the same).
"""


class UserError(Exception):
    """An error the user can fix; its message is printed as-is on one line."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))
