"""Reading a user's file (``read_bytes``, ``read_text``) and writing one atomically: the
only two ways files are touched.

``check_replaceable`` and ``remove_stale_temporaries`` are what an in-place edit of a
user's file (``eai680 set``) adds: the rewrite goes through a temporary file and a
rename, so it must first be sure that the rename keeps what the file was (its mode,
owner and links), and it clears what a killed edit left behind. ``OutputSet`` writes
the files of one result (the outputs of ``eai680 run``) as one unit.
"""
from __future__ import annotations

import math
import os
import re
import stat
import tempfile

from ..errors import UsageError

TMP_PREFIX = ".tmp-"   # atomic_write's temporaries: .tmp-XXXXXXXX-NAME beside NAME


def read_bytes(path: str, limit: int, what: str) -> bytes:
    """Read a user's file of at most ``limit`` bytes, opening it once (so a pipe such as
    ``<(cat P)`` works). A missing or unreadable file, a directory or a larger file is a
    UsageError naming the file and what was expected (``what``)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)
    except FileNotFoundError:
        raise UsageError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise UsageError(f"{path}: is a directory, expected {what}") from None
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from None
    if len(data) > limit:
        raise UsageError(f"{path}: larger than {limit} bytes, not {what}")
    return data


def read_text(path: str, limit: int, what: str, text: str | None = None,
              encoding: str = "utf-8") -> str:
    """A user's text file (read_bytes, then decoded): binary data (a NUL byte) or bytes
    that are not UTF-8 are a UsageError naming the file (and the line of the bad byte)
    and ``text``, what was expected (default ``what``)."""
    data = read_bytes(path, limit, what)
    text = text or what
    if b"\x00" in data:
        raise UsageError(f"{path}: binary data, expected {text}")
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise UsageError(f"{path}:{line}: not UTF-8 text, expected {text}") from None


def check_replaceable(path: str) -> None:
    """Refuse to rewrite ``path`` in place when the rename would not keep it as it is:
    not a regular file (a pipe, a device), read-only, other hard links (they would keep
    the old text), or an owner this process cannot give the new file."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise UsageError(f"{path}: no such file") from None
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise UsageError(f"{path}: not a regular file; an edit in place needs a file")
    if not st.st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH) or \
            not os.access(path, os.W_OK):
        raise UsageError(f"{path}: read-only; make it writable to edit it (file left unchanged)")
    if st.st_nlink > 1:
        raise UsageError(f"{path}: has {st.st_nlink} hard links; replacing it would leave the "
                         "other links with the old text (edit a copy; file left unchanged)")
    if st.st_uid != os.geteuid() and os.geteuid() != 0:
        raise UsageError(f"{path}: owned by another user (uid {st.st_uid}); the rewrite would "
                         "change its owner (file left unchanged)")


def remove_stale_temporaries(path: str) -> list:
    """Remove the temporaries a killed rewrite of ``path`` left beside it; return them.

    Only call this while holding the file's edit lock: then no other rewrite of this
    file is under way, so every temporary of its name is stale.
    """
    real = os.path.realpath(path)
    d, base = os.path.split(real)
    mine = re.compile(re.escape(TMP_PREFIX) + r"[A-Za-z0-9_]{8}-" + re.escape(base) + r"\Z")
    removed = []
    try:
        names = os.listdir(d)
    except OSError:
        return removed
    for name in names:
        if mine.match(name):
            try:
                os.unlink(os.path.join(d, name))
                removed.append(name)
            except OSError:
                pass       # not ours to remove after all (another owner): leave it
    return removed


def atomic_write(path: str, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and os.replace, keeping the
    mode, and the owner and group where this process may set them."""
    real = os.path.realpath(path)
    d = os.path.dirname(real)
    try:
        st = os.stat(real)
    except FileNotFoundError:
        st = None
    mode = st.st_mode & 0o7777 if st is not None else 0o644
    try:
        fd, tmp = tempfile.mkstemp(dir=d, prefix=TMP_PREFIX, suffix="-" + os.path.basename(real))
    except OSError as exc:
        raise UsageError(f"{path}: cannot write in {d}: {exc.strerror}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        if st is not None and (st.st_uid, st.st_gid) != (os.geteuid(), os.getegid()):
            try:
                os.chown(tmp, st.st_uid, st.st_gid)
            except PermissionError:
                pass       # a file we may write but not give away: it becomes ours
        os.replace(tmp, real)
    except OSError as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise UsageError(f"{path}: cannot write: {exc.strerror}; file left unchanged") from None
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class OutputSet:
    """Files of one result written as a unit: each to a temporary file beside it, then
    all renamed at the end, so a failure part-way never leaves a new file beside old
    ones (``eai680 run``: trace.csv, trace.units.csv and overloads.csv).

    ``open(name)`` gives a text handle on the temporary file for ``name``; ``commit()``
    flushes, syncs and renames every one and returns the paths written; ``discard()``
    removes the temporaries. A failed write or commit discards what was not yet renamed
    and raises a UsageError naming the file (and any already replaced).
    """

    def __init__(self, directory: str, names):
        self.dir = directory
        self.names = list(names)
        self._tmp: dict = {}

    def path(self, name: str) -> str:
        return os.path.join(self.dir, name)

    def open(self, name: str):
        if name not in self.names:
            raise ValueError(f"{name} is not one of {self.names}")
        try:
            os.makedirs(self.dir, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.dir, prefix=TMP_PREFIX, suffix="-" + name)
        except (FileExistsError, NotADirectoryError):
            raise UsageError(f"{self.dir}: not a folder, cannot write {name} in it") from None
        except OSError as exc:
            raise UsageError(f"{self.dir}: cannot write {name} there: "
                             f"{exc.strerror or exc}") from None
        fh = os.fdopen(fd, "w", encoding="utf-8", newline="")
        self._tmp[name] = (tmp, fh)
        return fh

    def write(self, name: str, text: str) -> None:
        fh = self.open(name)
        try:
            fh.write(text)
        except OSError as exc:
            self.discard()
            raise UsageError(f"{self.path(name)}: cannot write: "
                             f"{exc.strerror or exc}") from None

    def commit(self) -> list:
        """Rename every temporary onto its name; return the paths, in ``names`` order."""
        order = [n for n in self.names if n in self._tmp]
        try:
            for n in order:
                tmp, fh = self._tmp[n]
                fh.flush()
                os.fsync(fh.fileno())
                fh.close()
                if os.path.isdir(self.path(n)):
                    raise IsADirectoryError(21, "is a directory", self.path(n))
                try:
                    mode = os.stat(self.path(n)).st_mode & 0o7777
                except FileNotFoundError:
                    mode = 0o644
                os.chmod(tmp, mode)
        except OSError as exc:
            self.discard()
            raise UsageError(f"{exc.filename or self.dir}: cannot write: "
                             f"{exc.strerror or exc}") from None
        done = []
        for n in order:
            tmp, _ = self._tmp[n]
            try:
                os.replace(tmp, self.path(n))
            except OSError as exc:
                self.discard()
                raise UsageError(f"{self.path(n)}: cannot write: {exc.strerror or exc} "
                                 f"(replaced: {', '.join(done) or 'none'})") from None
            done.append(self.path(n))
            del self._tmp[n]
        return done

    def discard(self) -> None:
        """Remove every temporary file not yet renamed."""
        for tmp, fh in self._tmp.values():
            try:
                fh.close()
            except OSError:
                pass
            try:
                os.unlink(tmp)
            except OSError:
                pass
        self._tmp.clear()

    def remove_targets(self) -> list:
        """Remove the files of a previous result (regular files only); return their paths."""
        removed = []
        for n in self.names:
            p = self.path(n)
            if os.path.isfile(p) or os.path.islink(p):
                try:
                    os.unlink(p)
                except OSError:
                    continue
                removed.append(p)
        return removed


def finite_number(text: str) -> float | None:
    """The number ``text`` writes (float syntax, surrounding blanks allowed), or None when
    it is not one or is not finite: the one rule for a plain number read from a user's
    file or command line (a pot sheet's setting, a --vary value, a run folder's machine
    setting); expressions have their own parser (expr.py)."""
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None
