"""The checks a session log passes when it opens (requirement L5), before anything is
written: the SQLite header and ``application_id``, the schema version, the schema's
objects (exactly those palpate creates: no trigger, view, extra table or index), the
``-wal`` file's owner, the acknowledgement journal's counts against the log, and every
session's checksum chain (:mod:`palpate.runs.schema`).

Every check reads the log as SQLite sees it, the main file *with* its ``-wal``; the main
file alone is read only to tell a lost or swapped ``-wal`` (when it is unreadable on its
own, as after a checkpoint cut short by a full disk, the journal's log id stands in).

:class:`OpenChecks` holds them as methods of :class:`~palpate.runs.store.SessionStore`
(they read its ``path``, ``acks_path`` and record what they let pass in ``problems``).
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from palpate.errors import StoreError
from palpate.runs.schema import (
    APPLICATION_ID,
    COLUMNS,
    OLDEST_VERSION,
    SCHEMA_VERSION,
    chain_link,
    chain_seed,
    expected_objects,
    row_digest,
)

__all__ = ["OpenChecks", "corrupt", "ChainBreak", "verify_chains"]

_SQLITE_MAGIC = b"SQLite format 3\x00"


def corrupt(path: Path, why: str) -> StoreError:
    return StoreError(f"session log corrupt or unsupported: {str(path)!r}: {why}; the file was not modified")



class OpenChecks:
    """The open-time checks of a session log (mixed into the store)."""

    path: Path
    acks_path: Path
    readonly: bool
    problems: list[str]
    notes: list[str]
    tampered: dict[str, ChainBreak]
    _version: int
    _affected: set[str]

    def _check_files(
        self, exists: bool, journal: tuple[str, dict[str, tuple[int, int, str]]] | None, wal_present: bool, *, accept: bool
    ) -> str | None:
        """Checks before SQLite opens the log (nothing is written): the header, the
        journal's owner, and, with the ``-wal`` gone, what the main file alone holds.
        Returns the main file's log id (None for a new log or one from before log ids)."""
        if not exists:
            if journal is not None:
                raise StoreError(
                    f"there is no session log at {str(self.path)!r} but its acknowledgement journal "
                    f"{str(self.acks_path)!r} is there: the log it belongs to (id {journal[0]}) was deleted or moved. "
                    "Find that log, or move the journal away to start a new one"
                )
            return None
        self._check_header()
        try:
            main = self._main_file_view()
        except StoreError:
            if not wal_present:
                raise
            # The main file alone is not a database yet (a checkpoint that a full disk cut
            # short): SQLite reads it with its -wal, and the journal names the log's id.
            return None if journal is None else journal[0]
        log_id = main[0]
        if journal is not None and log_id is not None and journal[0] != log_id:
            if main[2] is not None:
                main[2].close()
            raise corrupt(
                self.path,
                f"its acknowledgement journal {str(self.acks_path)!r} belongs to another log "
                f"(log id {journal[0]}, this file's is {log_id}): a log copied over another?",
            )
        if not wal_present:
            self._check_wal_loss(main, journal, accept=accept)
        elif main[2] is not None:
            main[2].close()
        return log_id

    # --- lost or foreign write-ahead logs (L5) ----------------------------------------
    def _main_file_view(self) -> tuple[str | None, str | None, sqlite3.Connection | None]:
        """The log id and the open-for-writing mark as the *main file alone* holds them
        (SQLite's ``immutable`` mode ignores the ``-wal`` and writes nothing), and that
        read-only view (None for a log written before these marks existed)."""
        uri = f"file:{quote(str(self.path.resolve()))}?mode=ro&immutable=1"
        try:
            con = sqlite3.connect(uri, uri=True, isolation_level=None)
        except sqlite3.Error as exc:
            raise corrupt(self.path, str(exc)) from exc
        try:
            ver = con.execute("PRAGMA user_version").fetchone()[0]
            if not OLDEST_VERSION <= ver <= SCHEMA_VERSION:
                raise corrupt(self.path, f"schema version {ver}; this palpate reads versions {OLDEST_VERSION} to {SCHEMA_VERSION}")
            has_meta = con.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name='meta'").fetchone()
            if not has_meta:
                con.close()
                return None, None, None
            meta = dict(con.execute("SELECT key, value FROM meta WHERE key IN ('log_id', 'wal')").fetchall())
        except sqlite3.DatabaseError as exc:
            con.close()
            raise corrupt(self.path, str(exc)) from exc
        return meta.get("log_id"), meta.get("wal"), con

    def _check_wal_loss(
        self,
        main: tuple[str | None, str | None, sqlite3.Connection | None],
        journal: tuple[str, dict[str, tuple[int, int, str]]] | None,
        *,
        accept: bool,
    ) -> None:
        """The ``-wal`` file is gone: compare the main file alone with the journal, and
        refuse a log that was open for writing and has no journal to count with."""
        log_id, wal_mark, con = main
        try:
            if journal is not None and con is not None:
                self._check_acks(con, journal[1], "closed" if wal_mark == "closed" else "lost its write-ahead log", accept=accept)
            elif wal_mark == "open":
                msg = (
                    f"session log lost its write-ahead log: {str(self.path)!r} was not closed cleanly and its -wal file "
                    f"is gone, and there is no acknowledgement journal ({self.acks_path.name}) to count what is missing: "
                    "acknowledged samples may be missing. Restore the -wal file (and -acks) from where the log came "
                    "from, or open it with SessionStore.open_readonly(path, salvage=True) to export what is left"
                )
                if not accept:
                    raise StoreError(msg)
                self.problems.append(msg)
        finally:
            if con is not None:
                con.close()

    def _check_wal_owner(self, con: sqlite3.Connection, log_id: str | None) -> None:
        """The log id through SQLite (``-wal`` applied) must be the main file's."""
        if log_id is None:
            return
        r = con.execute("SELECT value FROM meta WHERE key = 'log_id'").fetchone()
        if r is None or r[0] != log_id:
            raise corrupt(
                self.path,
                f"its write-ahead log belongs to another database (log id {r[0] if r else None} through the -wal, "
                f"{log_id} in the file): a -wal file was swapped",
            )

    def _check_acks(self, con: sqlite3.Connection, acked: dict[str, tuple[int, int, str]], what: str, *, accept: bool) -> None:
        """Every session's acknowledged rows must be in the log as ``con`` sees it:
        as many rows, and the highest acknowledged seq with the digest it was committed
        with."""
        short: list[str] = []
        missing = 0
        for sid, (n, q, d) in acked.items():
            cnt = int(con.execute("SELECT COUNT(*) FROM measurements WHERE session_id = ?", (sid,)).fetchone()[0])
            row = con.execute("SELECT " + ", ".join(COLUMNS) + " FROM measurements WHERE session_id = ? AND seq = ?", (sid, q)).fetchone()
            if (cnt < n or row is None or _digest_or_none(row) != d) and verify_chains(con, only=sid):
                continue  # rows edited or deleted, not lost: the chain check reports it
            if cnt < n:
                missing += n - cnt
                short.append(f"session {sid}: {n} acknowledged, {cnt} in the log")
                self._affected.add(sid)
            elif row is None or _digest_or_none(row) != d:
                short.append(f"session {sid}: row seq {q} is not the one acknowledged")
                self._affected.add(sid)
        if not short:
            return
        if what == "closed":  # closed cleanly: nothing was in a -wal to lose
            head = (
                f"session log is missing acknowledged samples ({missing} missing) although it was closed cleanly: "
                "rows were deleted or the file was damaged"
            )
        elif what:  # the -wal file is gone
            head = f"session log lost its write-ahead log: {missing} acknowledged samples missing"
        else:
            head = (
                f"session log is missing acknowledged samples ({missing} missing): its write-ahead log was replaced, "
                "truncated, or not synced (synchronous=NORMAL does not survive a power loss; FULL does)"
            )
        msg = (
            f"{head} ({'; '.join(short[:3])}) in {str(self.path)!r}; it is not a shorter valid session. "
            "Restore the -wal file from where the log came from, or open it with "
            "SessionStore.open_readonly(path, salvage=True) to export what is left"
        )
        if not accept:
            raise StoreError(msg)
        self.problems.append(msg)

    # --- opening ---------------------------------------------------------------------
    def _check_existing(
        self,
        log_id: str | None,
        journal: tuple[str, dict[str, tuple[int, int, str]]] | None,
        wal_present: bool,
        ro_storage: bool,
        *,
        accept: bool,
        busy_timeout: float,
    ) -> sqlite3.Connection:
        """The checks through SQLite (main file plus ``-wal``), on a read-only connection,
        which is returned: a log that is refused is left as it was (a read-write
        connection would checkpoint, and delete a -wal it does not accept, when it
        closes). A writable open of a log whose chain breaks is refused here."""
        check = self._connect(readonly=True, busy_timeout=busy_timeout, storage_ro=ro_storage, wal_present=wal_present)
        try:
            self._version = self._check_schema(check)
            self._check_wal_owner(check, log_id)
            if journal is not None and wal_present:
                self._check_acks(check, journal[1], "", accept=accept)
            if self._version >= 2:
                self.tampered = verify_chains(check)
            elif self.readonly:
                self.notes.append(
                    f"session log {str(self.path)!r} is of schema version {self._version} (no checksums): opened "
                    "read-only, its rows not verified; a writable open computes their checksums"
                )
        except sqlite3.DatabaseError as exc:
            check.close()
            raise corrupt(self.path, str(exc)) from exc
        except StoreError:
            check.close()
            raise
        if self.tampered and not self.readonly:
            check.close()
            first = next(iter(self.tampered.values()))
            raise StoreError(
                f"session log tampered or corrupted: {str(self.path)!r}: {first.describe()}"
                + (f" (and {len(self.tampered) - 1} more session(s))" if len(self.tampered) > 1 else "")
                + "; nothing was written. Open it read-only (list, show, export) to read the intact sessions"
            )
        return check

    def _on_readonly_storage(self, *, readonly: bool) -> bool:
        """Whether the log is on read-only storage; a writable open of such a log is
        refused, saying so (never "corrupt")."""
        ro = _readonly_storage(self.path)
        if ro and not readonly:
            raise StoreError(
                f"session log {str(self.path)!r} is on read-only storage (a read-only file, directory or file system): "
                "it can be listed, shown and exported, not run or resumed; copy it somewhere writable to go on"
            )
        return ro

    def _connect(
        self, *, readonly: bool, busy_timeout: float, storage_ro: bool = False, wal_present: bool = True
    ) -> sqlite3.Connection:
        """A connection; read-only ones on read-only storage without a ``-wal`` read the
        main file as it is (SQLite's ``immutable``: it needs no ``-shm``)."""
        try:
            if readonly:
                base = f"file:{quote(str(self.path.resolve()))}?mode=ro"
                con = sqlite3.connect(base, uri=True, timeout=busy_timeout, isolation_level=None)
                if not storage_ro:
                    return con
                try:
                    con.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
                    self.notes.append(f"session log {str(self.path)!r} is on read-only storage: opened read-only")
                    return con
                except sqlite3.OperationalError:
                    con.close()
                    if wal_present:
                        raise
                con = sqlite3.connect(base + "&immutable=1", uri=True, timeout=busy_timeout, isolation_level=None)
                self.notes.append(
                    f"session log {str(self.path)!r} is on read-only storage without its -shm: opened read-only as it is"
                )
                return con
            return sqlite3.connect(str(self.path), timeout=busy_timeout, isolation_level=None)
        except sqlite3.Error as exc:
            if readonly and storage_ro:
                raise StoreError(
                    f"cannot read session log {str(self.path)!r} on read-only storage: {exc} (its -wal is there but "
                    "its -shm cannot be created: copy the log, -wal and -shm together somewhere writable)"
                ) from exc
            raise corrupt(self.path, str(exc)) from exc

    def _check_header(self) -> None:
        try:
            with open(self.path, "rb") as f:
                head = f.read(100)
        except OSError as exc:
            raise StoreError(f"cannot read session log {str(self.path)!r}: {exc}") from exc
        if len(head) < 100 or not head.startswith(_SQLITE_MAGIC):
            raise corrupt(self.path, "not an SQLite database (bad or missing header)")
        app = int.from_bytes(head[68:72], "big")
        if app != APPLICATION_ID:
            raise corrupt(self.path, f"application_id {app:#x} is not a palpate session log ({APPLICATION_ID:#x})")

    def _check_schema(self, con: sqlite3.Connection) -> int:
        """The log's ``application_id``, schema version (returned), page structure and
        schema objects, exactly those palpate creates (a trigger, view, extra table or
        index in a crafted log could change rows behind the store's back: refused before
        any write)."""
        app = con.execute("PRAGMA application_id").fetchone()[0]
        if app != APPLICATION_ID:
            raise corrupt(self.path, f"application_id {app:#x} is not a palpate session log")
        ver = int(con.execute("PRAGMA user_version").fetchone()[0])
        if not OLDEST_VERSION <= ver <= SCHEMA_VERSION:
            raise corrupt(self.path, f"schema version {ver}; this palpate reads versions {OLDEST_VERSION} to {SCHEMA_VERSION}")
        res = [r[0] for r in con.execute("PRAGMA quick_check").fetchall()]
        if res != ["ok"]:
            raise corrupt(self.path, f"quick_check: {'; '.join(map(str, res[:3]))}")
        found = frozenset(con.execute("SELECT type, name, tbl_name, sql FROM sqlite_master").fetchall())
        want = expected_objects(ver)
        extra = sorted(found - want)
        missing = sorted(want - found)
        if extra or missing:
            parts = []
            if extra:
                parts.append("objects palpate did not create: " + ", ".join(f"{t} {n!r}" for t, n, _, _ in extra[:5]))
            if missing:
                parts.append("missing or altered: " + ", ".join(f"{t} {n!r}" for t, n, _, _ in missing[:5]))
            raise corrupt(self.path, f"its schema holds {'; '.join(parts)}; it was refused before any write")
        return ver


@dataclass(frozen=True)
class ChainBreak:
    """Where a session's checksum chain breaks: the first row (``seq``) that does not
    match (``-1``: the session header, or rows out of order), and why."""

    session_id: str
    seq: int
    why: str

    def describe(self) -> str:
        where = "its header" if self.seq < 0 else f"row seq {self.seq}"
        return f"session {self.session_id}: {where} fails its checksum ({self.why}); rows before it are intact"


_TEXT_TEST = tuple(f"typeof({c}) IN ('text', 'blob')" for c in COLUMNS)


def verify_chains(con: sqlite3.Connection, *, only: str | None = None) -> dict[str, ChainBreak]:
    """Walk every session's measurements (or session ``only``'s) in seq order and
    recompute the chain; return the first break of each session whose chain does not
    hold (empty when all do; a log without the ``chain`` column has none to check)."""
    breaks: dict[str, ChainBreak] = {}
    cols = {r[1] for r in con.execute("PRAGMA table_info(measurements)")}
    if "chain" not in cols:
        return breaks
    heads = con.execute("SELECT id, kind, created, spec, code_hash FROM sessions" + (" WHERE id = ?" if only else ""),
                        (only,) if only else ()).fetchall()
    known = set()
    for sid, kind, created, spec, code in heads:
        known.add(sid)
        try:
            prev = chain_seed(sid, kind, created, spec, code)
        except (TypeError, ValueError) as exc:
            breaks[str(sid)] = ChainBreak(str(sid), -1, f"header unreadable: {exc}")
            continue
        text = con.execute(
            "SELECT MIN(seq) FROM measurements WHERE session_id = ? AND (" + " OR ".join(_TEXT_TEST) + ")", (sid,)
        ).fetchone()[0]
        cur = con.execute("SELECT " + ", ".join(COLUMNS) + ", chain FROM measurements WHERE session_id = ? ORDER BY seq", (sid,))
        for r in cur.fetchall():
            if text is not None and r[0] == text:
                breaks[str(sid)] = ChainBreak(str(sid), _as_int(r[0]), "text in a number column")
                break
            link = chain_link(prev, r[:-1])
            if r[-1] != link:
                why = "no checksum" if r[-1] is None else "edited, corrupted, inserted or deleted row"
                breaks[str(sid)] = ChainBreak(str(sid), _as_int(r[0]), why)
                break
            prev = link
    for (sid,) in con.execute("SELECT DISTINCT session_id FROM measurements"):
        if sid not in known and only is None:
            breaks[str(sid)] = ChainBreak(str(sid), -1, "measurements of a session that does not exist")
    return breaks


def _readonly_storage(path: Path) -> bool:
    """Whether the log at ``path`` cannot be written: a read-only file system (checked
    first: it stops root too), or a file or directory without write permission."""
    parent = path.resolve().parent
    with contextlib.suppress(OSError, AttributeError):
        if os.statvfs(parent).f_flag & os.ST_RDONLY:
            return True
    return not os.access(path, os.W_OK) or not os.access(parent, os.W_OK)


def _as_int(v: object) -> int:
    try:
        return int(v)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        return -1


def _digest_or_none(row: tuple[object, ...]) -> str | None:
    try:
        return row_digest(row)
    except (TypeError, ValueError):
        return None
