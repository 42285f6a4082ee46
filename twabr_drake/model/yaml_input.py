"""Reading small YAML input files (robot files) safely, with one-line errors.

:func:`read_yaml` reads a regular file of at most :data:`MAX_FILE_BYTES`
(FIFOs, devices and directories are refused before anything is read, so
``/dev/zero`` or a FIFO cannot hang or exhaust memory), decodes it as UTF-8
(a decoding error names the file and the byte offset), and parses it with a
safe loader that

- reads numbers as numbers (:data:`twabr_drake.numeric.DECIMAL`): ``1e-9``,
  ``1E5``, ``+2e3`` and ``5e-2`` are floats (PyYAML's YAML 1.1 resolver needs a
  dot and reads ``1e-9`` as a string), ``010`` is 10; spellings that are not
  plain decimal numbers stay strings, so a key that needs a number refuses them:
  ``1_0`` and ``0.0_1`` (YAML 1.1 and Python drop the underscore), ``0x10``,
  ``0o17``, ``1:30`` (YAML 1.1 sexagesimal, 90);
- allows at most :data:`MAX_ALIASES` aliases and :data:`MAX_DEPTH` levels of
  nesting (an alias "billion laughs" bomb or a deep nest is refused);
- refuses duplicate keys (``M: 1`` then ``M: 2`` would otherwise keep the last).

:func:`short_repr` cuts any value, however large or nested, to a readable
length for error messages.
"""

from __future__ import annotations

from twabr_drake.errors import SHORT_REPR_CHARS, InputError, short_repr  # noqa: F401  (re-exported)

import os
import re
import stat
from pathlib import Path

import yaml

MAX_FILE_BYTES = 256 * 1024  # bytes; a robot file is a few hundred
MAX_ALIASES = 16
MAX_DEPTH = 16

_INT_TAG, _FLOAT_TAG = "tag:yaml.org,2002:int", "tag:yaml.org,2002:float"
# Decimal integers without leading zeros (PyYAML reads 010 as octal 8: here it is the float 10).
_INT_PLAIN = re.compile(r"^[-+]?(0|[1-9][0-9]*)$")
# Every other decimal number (a dot or an exponent or leading zeros), and YAML's .inf / .nan.
_FLOAT_PLAIN = re.compile(r"^(?:[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
                          r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$")


def short_path(path, limit: int = 240) -> str:
    """A path as text, cut in the middle to about ``limit`` characters (the file name stays)."""
    text = str(path).replace("\n", "\\n")
    if len(text) <= limit:
        return text
    keep = (limit - 3) // 2
    return text[:keep] + "..." + text[-keep:]


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 floats, bounded aliases and depth, no duplicate keys."""

    def __init__(self, stream):
        super().__init__(stream)
        self._aliases = 0
        self._depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                raise yaml.composer.ComposerError(None, None, f"more than {MAX_ALIASES} aliases (*name)",
                                                  self.peek_event().start_mark)
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise yaml.composer.ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels",
                                              self.peek_event().start_mark)
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode):
                if key_node.value in seen and key_node.value != "<<":
                    raise yaml.constructor.ConstructorError(None, None, f"duplicate key {short_repr(key_node.value)}",
                                                            key_node.start_mark)
                seen.add(key_node.value)
        return super().construct_mapping(node, deep=deep)


# PyYAML's int and float resolvers (underscores, 0x, 0o, sexagesimal) out; the plain ones in.
_BoundedLoader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag not in (_INT_TAG, _FLOAT_TAG)]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_BoundedLoader.add_implicit_resolver(_INT_TAG, _INT_PLAIN, list("-+0123456789"))
_BoundedLoader.add_implicit_resolver(_FLOAT_TAG, _FLOAT_PLAIN, list("-+0123456789."))


def _read_bounded(path: Path, what: str, limit: int = MAX_FILE_BYTES) -> bytes:
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; fstat then refuses it.
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as err:
        raise InputError(f"cannot read {what} {short_path(path)}: {err.strerror}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = ("a directory" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode)
                    else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file")
            raise InputError(f"cannot read {what} {short_path(path)}: it is {kind}, not a regular file")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(limit + 1 - size, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as err:
        raise InputError(f"cannot read {what} {short_path(path)}: {err.strerror}") from None
    finally:
        os.close(fd)
    if size > limit:
        raise InputError(f"{short_path(path)}: {what} larger than {limit} bytes")
    return b"".join(chunks)


def read_text(path, what: str = "file", limit: int = MAX_FILE_BYTES) -> str:
    """The text of a small input file: a regular file (no FIFO, device or folder)
    of at most ``limit`` bytes, UTF-8 (a leading byte-order mark dropped); every
    failure is a one-line :class:`InputError` naming the file.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, for messages ("trajectory file").
    limit : int
        Largest size, bytes.
    """
    path = Path(path)
    raw = _read_bounded(path, what, limit)
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise InputError(f"{short_path(path)}: {what} is not UTF-8 text (byte 0x{raw[err.start]:02x} at offset "
                         f"{err.start})") from None


def read_yaml(path, what: str = "file"):
    """Read and parse a small YAML file; every failure is a one-line ``ValueError``.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, for messages ("robot file").

    Returns
    -------
    The parsed document (``None`` for an empty file).
    """
    path = Path(path)
    name = short_path(path)
    text = read_text(path, what)
    try:
        return yaml.load(text, Loader=_BoundedLoader)
    except yaml.reader.ReaderError as err:
        raise InputError(f"{name}: not valid YAML: character {short_repr(err.character)} at offset {err.position} "
                         "is not allowed") from None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = " ".join(str(err.problem or err.context or "syntax error").split())
        raise InputError(f"{name}: not valid YAML{where}: {problem[:SHORT_REPR_CHARS]}") from None
    except yaml.YAMLError as err:
        problem = " ".join(str(err).split())
        raise InputError(f"{name}: not valid YAML: {problem[:SHORT_REPR_CHARS]}") from None
    except (ValueError, RecursionError, MemoryError) as err:  # e.g. an integer of more than 4300 digits
        problem = " ".join(str(err).split())
        raise InputError(f"{name}: cannot parse {what}: {problem[:SHORT_REPR_CHARS]}") from None
