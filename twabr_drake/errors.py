"""The project's one exception for bad input.

Everything a user can get wrong (a robot file, a flag, an argument of the
Python API) raises :class:`InputError` with one line naming the bad value and
what is allowed. It is a ``ValueError``, so scripts that catch ``ValueError``
keep working; the CLI turns it into one line on stderr and exit code 2, and
shows any other exception with its traceback: that is a bug.
"""

import reprlib

SHORT_REPR_CHARS = 60  # characters of a value shown in an error message

_repr = reprlib.Repr()
_repr.maxlevel, _repr.maxdict, _repr.maxlist, _repr.maxtuple = 2, 4, 4, 4
_repr.maxstring, _repr.maxother, _repr.maxlong = SHORT_REPR_CHARS, SHORT_REPR_CHARS, SHORT_REPR_CHARS


class InputError(ValueError):
    """Bad input: the message names the field, the value and the allowed range."""


def short_repr(value, limit: int = SHORT_REPR_CHARS) -> str:
    """``repr(value)`` cut to about ``limit`` characters, in bounded time and memory
    (a bad value shown in an error message)."""
    text = _repr.repr(value)
    text = text.replace("\n", "\\n")
    return text if len(text) <= limit else text[: limit - 3] + "..."
