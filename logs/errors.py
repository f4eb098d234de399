"""The one exception type a user sees.

It lives in the lowest room so that every room (logs, metrics, priboot, datagen) can raise
it; the command line prints its message on one line and exits non-zero.
"""


class PribootError(Exception):
    """An error the user can act on: says what was wrong, with which file or value."""
