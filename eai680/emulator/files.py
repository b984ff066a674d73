"""Reading a user's file and writing one atomically: the only two ways files are touched."""
from __future__ import annotations

import os
import tempfile

from ..errors import UsageError


def read_bytes(path: str, limit: int, what: str) -> bytes:
    """Read at most ``limit`` bytes of a user's file; a missing or unreadable file, or a
    directory, is a UsageError naming the file and what was expected (``what``)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)
    except FileNotFoundError:
        raise UsageError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise UsageError(f"{path}: is a directory, expected {what}") from None
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from None
    return data


def atomic_write(path: str, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and os.replace, keeping its mode."""
    real = os.path.realpath(path)
    d = os.path.dirname(real)
    try:
        mode = os.stat(real).st_mode & 0o7777
    except FileNotFoundError:
        mode = 0o644
    try:
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix="-" + os.path.basename(real))
    except OSError as exc:
        raise UsageError(f"{path}: cannot write in {d}: {exc.strerror}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, real)
    except OSError as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise UsageError(f"{path}: cannot write: {exc.strerror}; file left unchanged") from None
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


# ------------------------------------------------------------------ editing
