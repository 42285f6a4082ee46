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


# How alike a misspelt name and a known one must be for a suggestion (difflib's ratio).
SUGGESTION_CUTOFF = 0.6


def closest(word, choices) -> str | None:
    """The known name ``word`` most likely misspells (difflib, case-insensitive), or None."""
    if not isinstance(word, str):
        return None
    choices = [c for c in choices if isinstance(c, str)]
    by_lower = {c.lower(): c for c in choices}
    if word.lower() in by_lower and by_lower[word.lower()] != word:
        return by_lower[word.lower()]
    import difflib  # start-up: only when a name is misspelt

    match = difflib.get_close_matches(word.lower(), list(by_lower), n=1, cutoff=SUGGESTION_CUTOFF)
    return by_lower[match[0]] if match else None


def did_you_mean(words, choices) -> str:
    """``"; did you mean 'Jyy' for 'Jyyy'?"`` for the misspelt ``words`` that have a close known
    name among ``choices`` (:func:`closest`), else ``""``: the tail of an "unknown key" message."""
    pairs = [(w, closest(w, choices)) for w in words]
    pairs = [(w, c) for w, c in pairs if c is not None]
    if not pairs:
        return ""
    if len(words) == 1:
        return f"; did you mean {pairs[0][1]!r}?"
    return "; did you mean " + ", ".join(f"{c!r} for {short_repr(w)}" for w, c in pairs) + "?"


def interrupted(err: BaseException) -> bool:
    """Whether ``err`` is, or was caused by, a KeyboardInterrupt: a Ctrl-C inside an extension
    module's import surfaces as its ``ImportError: initialization failed`` (pybind11), the
    KeyboardInterrupt as its cause."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return True
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return False
