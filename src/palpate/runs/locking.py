"""The writer's lock on a session (requirement L4) and what a stale lock says (L2).

One process at a time writes a session: :meth:`SessionLocks.acquire` refuses a second
writer with "session ... locked by pid N" and takes over a lock whose process on this
host is gone. A session stored as ``running`` whose lock is stale reads ``interrupted``
(:meth:`SessionLocks._stale_lock`). Mixed into :class:`~palpate.runs.store.SessionStore`.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sqlite3
import time
from collections.abc import Iterator
from typing import Any

from palpate.errors import StoreError

__all__ = ["SessionLocks", "pid_alive"]


class SessionLocks:
    """The locking methods of the store (they use its ``db``, ``_tx``, ``info`` and
    ``_ack_state``)."""

    _locks: set[str]

    @property
    def db(self) -> sqlite3.Connection:  # pragma: no cover - the store's
        raise NotImplementedError

    def _tx(self) -> contextlib.AbstractContextManager[sqlite3.Connection]:  # pragma: no cover - the store's
        raise NotImplementedError

    def info(self, session_id: str) -> Any:  # pragma: no cover - the store's
        raise NotImplementedError

    def _ack_state(self, session_id: str) -> None:  # pragma: no cover - the store's
        raise NotImplementedError

    def lock(self, session_id: str) -> contextlib.AbstractContextManager[None]:
        """Hold the writer's lock on a session for a ``with`` block."""

        @contextlib.contextmanager
        def cm() -> Iterator[None]:
            self.acquire(session_id)
            try:
                yield
            except BaseException:
                # A log that cannot be written cannot release either: the first error is
                # the one to see (the lock is taken over once this process is gone).
                with contextlib.suppress(StoreError):
                    self.release(session_id)
                raise
            self.release(session_id)

        return cm()

    def acquire(self, session_id: str) -> None:
        """Take the writer's lock; ``StoreError("session ... locked by pid N")`` if a live
        process holds it."""
        self.info(session_id)
        me, host = os.getpid(), socket.gethostname()
        with self._tx() as db:
            r = db.execute("SELECT pid, host FROM locks WHERE session_id = ?", (session_id,)).fetchone()
            if r is not None and int(r[0]) != me:
                pid, h = int(r[0]), str(r[1])
                if h != host or pid_alive(pid):
                    raise StoreError(f"session {session_id} locked by pid {pid} on {h}; is another palpate running it?")
            db.execute("INSERT OR REPLACE INTO locks VALUES (?, ?, ?, ?)", (session_id, me, host, time.time()))
        self._locks.add(session_id)
        self._ack_state(session_id)

    def release(self, session_id: str) -> None:
        with self._tx() as db:
            db.execute("DELETE FROM locks WHERE session_id = ? AND pid = ?", (session_id, os.getpid()))
        self._locks.discard(session_id)

    def _require_lock(self, session_id: str) -> None:
        if session_id not in self._locks:
            raise StoreError(f"session {session_id} is not locked by this process (pid {os.getpid()}); call lock() first")

    def _stale_lock(self, session_id: str) -> str:
        """Why a session stored as ``running`` has no live writer ("" if it has one, or
        if its writer is on another host and cannot be checked)."""
        if session_id in self._locks:
            return ""
        r = self.db.execute("SELECT pid, host FROM locks WHERE session_id = ?", (session_id,)).fetchone()
        if r is None:
            return "its writer stopped without closing it (no lock held)"
        pid, host = int(r[0]), str(r[1])
        if host == socket.gethostname() and not pid_alive(pid):
            return f"its writer, pid {pid}, is gone (stale lock)"
        return ""


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
        return state not in ("Z", "X")
    except (OSError, IndexError):
        return True

