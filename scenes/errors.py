"""The user-error type: one line naming the input, the problem and the fix.

It lives in ``scenes/`` because ``scenes/`` stands alone (it imports nothing from ``harness/``)
and its loaders and generators are where most user mistakes are found: a missing mesh, NaN
vertices, a header that disagrees with the body. ``harness.errors`` re-exports the same class as
``UserError``, so ``except harness.errors.UserError`` catches what ``scenes`` raises and every
existing import keeps working.

A mistake the user can correct raises `UserError`; the CLI prints its message on one line and
exits with status 2, no traceback. Anything else is a bug and raises normally (asv's
``util.UserError`` does the same).
"""


class UserError(Exception):
    """An error the user can fix; its message is printed as-is on one line."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))
