"""Writing output files without ever destroying an input (requirement L5).

:func:`atomic_output` writes through a temporary file in the target's own directory and
renames it into place only once it is complete and synced, so an error, a full disk or a
killed process leaves the old file as it was. :func:`check_output_path` refuses a target
whose directory is missing (it is never created), that is the session log or one of its
companion files, or that is any other SQLite database. :func:`check_session_id` and
:func:`output_name` keep file names derived from session ids inside the chosen directory.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from palpate.errors import ConfigError

__all__ = ["SESSION_ID_PATTERN", "LOG_SUFFIXES", "atomic_output", "check_output_path", "check_session_id", "output_name", "log_files"]

#: A session id: 1 to 64 characters, letters, digits, ``_``, ``.`` and ``-``, starting with
#: a letter or digit (no path separator, no leading dot or dash).
SESSION_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")
_SQLITE_MAGIC = b"SQLite format 3\x00"
#: Files that belong to a session log ``<log>``: SQLite's and palpate's companions.
LOG_SUFFIXES = ("", "-wal", "-shm", "-journal", "-acks")


def check_session_id(session_id: str) -> str:
    """``session_id`` if it matches :data:`SESSION_ID_PATTERN`, else ``ConfigError``."""
    if not isinstance(session_id, str) or SESSION_ID_PATTERN.fullmatch(session_id) is None:
        raise ConfigError(
            f"invalid session id {session_id!r}: use 1 to 64 letters, digits, '_', '.' or '-', "
            "starting with a letter or digit"
        )
    return session_id


def output_name(session_id: str, suffix: str) -> Path:
    """The default output file of a session (``<id><suffix>`` in the working directory),
    with every character outside :data:`SESSION_ID_PATTERN`'s set replaced by ``_`` and a
    leading dot removed, so it never names another directory."""
    name = _UNSAFE.sub("_", session_id).lstrip(".") or "session"
    return Path(name + suffix)


def log_files(log: str | os.PathLike[str]) -> list[Path]:
    """The session log ``log`` and its companion files (``-wal``, ``-shm``, ``-journal``,
    ``-acks``), whether or not they exist."""
    return [Path(str(log) + s) for s in LOG_SUFFIXES]


def _same_file(a: Path, b: Path) -> bool:
    with contextlib.suppress(OSError):
        if os.path.samefile(a, b):
            return True
    return os.path.realpath(a) == os.path.realpath(b)


def _same_dir(a: Path, b: Path) -> bool:
    return os.path.realpath(a or ".") == os.path.realpath(b or ".")


def check_output_path(path: str | os.PathLike[str], *, protect: Iterable[str | os.PathLike[str]] = ()) -> Path:
    """Validate an output file before anything is computed or written; returns it.

    Refused (``ConfigError``, one line): a missing directory (not created), a directory,
    any file of ``protect`` (compared by :func:`os.path.samefile` and by real path, so a
    symlink or a hard link to the log is caught too) or named after one of them beside it
    (``<log>.<id>.stop``, ``<log>-acks.rejected-...``), and an existing SQLite database (a
    session log is never overwritten by an export or a figure).
    """
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"output directory {str(parent)!r} does not exist (it is not created): create it first")
    if p.is_dir():
        raise ConfigError(f"output {str(p)!r} is a directory; name a file")
    for q in map(Path, protect):
        if _same_file(p, q):
            raise ConfigError(f"refusing to write {str(p)!r}: it is the session log or one of its files ({str(q)!r})")
        if p.name.startswith((q.name + ".", q.name + "-")) and _same_dir(p.parent, q.parent):
            # named after the log, beside it: a companion (a stop request, a set-aside journal)
            raise ConfigError(f"refusing to write {str(p)!r}: it is named after the session log {str(q)!r}, beside it")
    if p.is_file():
        try:
            with open(p, "rb") as f:
                head = f.read(len(_SQLITE_MAGIC))
        except OSError:
            head = b""
        if head == _SQLITE_MAGIC:
            raise ConfigError(f"refusing to overwrite {str(p)!r}: it is an SQLite database (a session log?)")
    return p


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str], *, protect: Iterable[str | os.PathLike[str]] = ()) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same directory, same suffix) to write;
    when the block ends without an error the temporary file is synced and renamed onto
    ``path`` (:func:`os.replace`), otherwise it is removed and ``path`` is left as it
    was. ``path`` is checked first (:func:`check_output_path` with ``protect``)."""
    target = check_output_path(path, protect=protect)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + target.suffix, dir=target.parent or ".")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, _mode_for(target))
        check_output_path(target, protect=protect)  # again: the target may have appeared meanwhile
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    with contextlib.suppress(OSError):  # the rename itself durable (POSIX)
        dfd = os.open(target.parent or ".", os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)



def _mode_for(target: Path) -> int:
    """The permissions the output gets: the replaced file's, else the default ones
    (``0o666`` less the umask), not the temporary file's private ``0o600``."""
    with contextlib.suppress(OSError):
        return stat.S_IMODE(target.stat().st_mode)
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask
