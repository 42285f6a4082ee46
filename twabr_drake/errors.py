"""The project's one exception for bad input.

Everything a user can get wrong (a robot file, a flag, an argument of the
Python API) raises :class:`InputError` with one line naming the bad value and
what is allowed. It is a ``ValueError``, so scripts that catch ``ValueError``
keep working; the CLI turns it into one line on stderr and exit code 2, and
shows any other exception with its traceback: that is a bug.
"""


class InputError(ValueError):
    """Bad input: the message names the field, the value and the allowed range."""
