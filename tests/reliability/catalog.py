"""What the test suite reports: the figures of docs/requirements.md (reliability figures) and the hazard
table of its section (a).

Every figure the summary can show is declared here once, with its target. Tests record
the values they measured against these keys (``reliability.record("probe_parser",
"malformed_accepted", n, of=tried)``); a key that is not declared here is refused, so a
typo fails the test instead of silently leaving a figure "not measured". A declared
figure that no test recorded in a run is reported as *not measured*, never as passing.

Kinds of figure (how the observations of several tests combine):

* ``count``: values are summed; each observation may carry ``of`` (the number of trials
  it was counted over), summed too. Targets ``zero`` (the sum is 0) and ``all`` (the sum
  equals ``of``: N/N) read them.
* ``max``: the largest value is kept (the worst case); each observation may carry its own
  ``limit`` (target ``within_limits``: every observation is within its limit).
* ``samples``: every value is kept; the summary gives n, the worst and the 99th
  percentile, and ``within_limits`` is checked per observation as for ``max``.

Observations may name a class (``cls``: a fault class, a limit, a malformed-input class);
a figure lists the classes docs/requirements.md expects, and those no test recorded are listed as
not measured, with the reason where one is known.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Literal

__all__ = [
    "Target",
    "Figure",
    "FIGURES",
    "HAZARDS",
    "CASES",
    "NOT_APPLICABLE_CASES",
    "SAFETY_MODULES",
    "figure",
    "hazards_of",
]

Kind = Literal["count", "max", "samples"]
TargetKind = Literal["zero", "all", "at_most", "at_least", "within_limits", "report"]


@dataclass(frozen=True)
class Target:
    """What a figure must reach. ``report`` has no pass/fail; its optional ``aim`` is
    shown as reached or not without failing the figure."""

    kind: TargetKind
    bound: float | None = None
    aim: Target | None = None

    def __post_init__(self) -> None:
        needs_bound = self.kind in ("at_most", "at_least")
        if needs_bound != (self.bound is not None):
            raise ValueError(f"Target {self.kind!r} {'needs' if needs_bound else 'takes no'} bound; got {self.bound!r}")
        if self.aim is not None and self.kind != "report":
            raise ValueError(f"only a 'report' target has an aim; got {self.kind!r}")

    def describe(self) -> str:
        """The target as the summary prints it (``= 0``, ``N/N``, ``<= 100``, ...)."""
        if self.kind == "zero":
            return "= 0"
        if self.kind == "all":
            return "N/N"
        if self.kind == "at_most":
            return f"<= {_num(self.bound)}"
        if self.kind == "at_least":
            return f">= {_num(self.bound)}"
        if self.kind == "within_limits":
            return "each within its limit"
        return "report" + (f" (aim {self.aim.describe()})" if self.aim is not None else "")

    def check(self, value: float, of: float | None, limits_ok: bool | None) -> bool | None:
        """Whether ``value`` (with its trial count ``of`` and, for ``within_limits``,
        whether every observation kept its limit) meets the target; None for ``report``."""
        if self.kind == "zero":
            return value == 0
        if self.kind == "all":
            return of is not None and of > 0 and value == of
        if self.kind == "at_most":
            assert self.bound is not None
            return value <= self.bound
        if self.kind == "at_least":
            assert self.bound is not None
            return value >= self.bound
        if self.kind == "within_limits":
            return bool(limits_ok)
        return None


ZERO = Target("zero")
ALL = Target("all")
REPORT = Target("report")
WITHIN = Target("within_limits")


def _num(x: float | None) -> str:
    if x is None:
        return "-"
    if float(x).is_integer() and abs(x) < 1e15:
        return f"{int(x):,}"
    return f"{x:.4g}"


@dataclass(frozen=True)
class Figure:
    """One figure of the reliability figures.

    ``area`` and ``key`` name it in :meth:`Reliability.record` calls; ``title`` is
    the requirements' wording; ``cases`` the test cases (P1..C3) it reports on. ``unit`` is
    the unit values are recorded in (SI: ``s``, ``B``) and ``show`` how the summary
    prints them (``ms``, ``MiB``). ``classes`` the classes docs/requirements.md names; ``reasons``
    why a class is not measured by the tests, where that is known in advance;
    ``not_applicable`` why the whole figure does not apply; ``note`` what the figure
    covers, printed with it.
    """

    area: str
    key: str
    title: str
    kind: Kind
    target: Target
    cases: tuple[str, ...] = ()
    unit: str = ""
    show: str = ""
    classes: tuple[str, ...] = ()
    reasons: Mapping[str, str] = field(default_factory=dict)
    not_applicable: str = ""
    note: str = ""

    @property
    def id(self) -> str:
        """``area/key``."""
        return f"{self.area}/{self.key}"

    def display(self, value: float | None) -> str:
        """``value`` (recorded in ``unit``) in the printed unit."""
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return str(value)
        factor = {("s", "ms"): 1e3, ("B", "MiB"): 1 / 2**20, ("", "%"): 1.0}.get((self.unit, self.show), 1.0)
        unit = self.show or self.unit
        v = value * factor
        text = _num(round(v, 1) if unit in ("ms", "MiB") else v)
        return f"{text} {unit}".strip() if unit and unit != "%" else (text + unit)


_FAULT_CLASSES = (
    "disconnect", "silence", "empty reads", "stale state", "invalid ts", "move rejected", "wait False",
    "goal missed", "FAULT", "tracking", "contact mismatch", "overforce", "hard stop", "sensor stuck",
    "red field", "disk full", "I/O error",
)  # fmt: skip
_NO_FORCE_LIMIT = (
    "no F_max run-time force check exists yet (requirement R2): the controller stops on the "
    "probe's hard stop and on indentation, not on a force limit"
)

FIGURES: tuple[Figure, ...] = (
    # --- probe parser (P1, P5) -------------------------------------------------------
    Figure("probe_parser", "malformed_tried", "malformed inputs tried (Hypothesis examples plus corpus), by class",
           "count", Target("report", aim=Target("at_least", 10_000)), ("P1", "P5"),
           classes=("random bytes", "cut short", "no newline", "invalid UTF-8", "overlong", "empty line",
                    "bad checksum", "no checksum", "field count", "bad field", "count out of range")),
    Figure("probe_parser", "malformed_accepted", "malformed frames accepted as measurements", "count", ZERO, ("P1", "P5")),
    Figure("probe_parser", "reader_crashes", "uncaught exceptions or crashes in the reader", "count", ZERO, ("P1",)),
    Figure("probe_parser", "valid_parsed", "valid frames parsed / valid frames sent", "count", ALL, ("P1",)),
    # --- stream integrity (P3) -------------------------------------------------------------
    Figure("stream_integrity", "gaps_detected", "missing frames detected / injected (drops and late frames)",
           "count", ALL, ("P3",)),
    Figure("stream_integrity", "duplicates_dropped", "duplicates dropped / injected", "count", ALL, ("P3",)),
    Figure("stream_integrity", "rate_alarm_latency", "rate-monitor alarm latency after the rate leaves tolerance",
           "samples", WITHIN, ("P3",), unit="s", show="ms"),
    # --- fault injection (P4, P6, P7, R5-R8, L3) ---------------------------------------------
    Figure("fault_injection", "injections", "injections per class", "count", REPORT,
           ("P4", "P6", "P7", "R5", "R6", "R7", "R8", "L3"), classes=_FAULT_CLASSES,
           reasons={"overforce": _NO_FORCE_LIMIT}),
    Figure("fault_injection", "safe_stops", "injections that ended in a safe stop / total", "count", ALL,
           ("P4", "R5", "R6", "R7", "R8", "L3"), classes=_FAULT_CLASSES, reasons={"overforce": _NO_FORCE_LIMIT}),
    Figure("fault_injection", "motion_after_fault", "motion commands sent after a fault was detected", "count", ZERO,
           ("R7", "P4")),
    Figure("fault_injection", "time_to_safe_stop",
           "time to safe stop, worst and p99 (simulated time), each within its documented deadline",
           "samples", WITHIN, ("P4", "R5", "R7"), unit="s", show="ms",
           note="classes with a fixed detection deadline only; tracking, contact and dropped-command trips are "
                "debounced by tracking_latency after the deviation exceeds its tolerance (tested separately)"),
    Figure("fault_injection", "auto_reenables", "automatic re-enables or re-homes after a fault", "count", ZERO, ("R7",)),
    # --- boundary values (R1-R3, P5, P6) ------------------------------------------------------
    Figure("boundary_values", "limit_checks", "limit checks at limit - eps / limit / limit + eps that behave as specified",
           "count", ALL, ("R1", "R2", "R3", "P5", "P6"),
           classes=("workspace", "indentation", "speed", "hard stop", "force", "unwrap +-4000", "counts 0 and 4095"),
           reasons={"force": _NO_FORCE_LIMIT}),
    Figure("boundary_values", "refused_executed", "refused targets that were executed", "count", ZERO, ("R1", "R4")),
    # --- GP numerics (G1-G6) -------------------------------------------------------------------
    Figure("gp_numerics", "degenerate_cases", "degenerate cases run (G1-G6)", "count", REPORT,
           ("G1", "G2", "G3", "G4", "G5", "G6"), classes=("G1", "G2", "G3", "G4", "G5", "G6")),
    Figure("gp_numerics", "nonfinite_as_valid", "non-finite posterior outputs returned as valid", "count", ZERO,
           ("G1", "G4", "G5")),
    Figure("gp_numerics", "negative_variances", "negative posterior variances", "count", ZERO, ("G1", "G4")),
    Figure("gp_numerics", "largest_jitter", "largest jitter added to the diagonal beyond the noise (x signal variance)", "max", REPORT,
           ("G1", "G4")),
    Figure("gp_numerics", "clean_failures", "refusals raised cleanly (DataError, NumericalFailure, NoContrastError) / raised",
           "count", ALL, ("G2", "G3", "G4", "G5", "G6")),
    Figure("gp_numerics", "fit_time", "fit time of make_model's choice, raster samples of `palpate bench scale`",
           "max", REPORT, ("G6",), unit="s", classes=("n=16", "n=200", "n=2000", "n=11774"),
           note="n <= 500: the exact GP, above: LocalGP (make_model's choice); the exact GP at n = 11,774 is not run "
                "in tests (28-52 s and 1.45 GiB, docs/scale.md, `palpate bench scale`)"),
    Figure("gp_numerics", "fit_peak_memory", "peak traced memory of that fit", "max", REPORT, ("G6",), unit="B",
           show="MiB", classes=("n=16", "n=200", "n=2000", "n=11774")),
    # --- durability (L1-L3) -------------------------------------------------------------------
    Figure("durability", "kill9_trials", "kill -9 trials", "count", Target("report", aim=Target("at_least", 200)), ("L1",)),
    Figure("durability", "acked_lost", "acknowledged measurements lost", "count", ZERO, ("L1",)),
    Figure("durability", "duplicates_after_resume", "duplicate measurements after resume", "count", ZERO, ("L1", "L2")),
    Figure("durability", "integrity_failures", "integrity_check failures", "count", ZERO, ("L1", "L5")),
    Figure("durability", "unacked_tail", "largest unacknowledged tail, samples (committed but not acknowledged)",
           "max", WITHIN, ("L1",)),
    Figure("durability", "unacked_tail_time", "largest unacknowledged tail, simulated time", "max", REPORT, ("L1",),
           unit="s", show="ms"),
    Figure("durability", "resumes", "interrupted sessions resumed to completion / interrupted", "count", ALL, ("L2",)),
    Figure("durability", "resumes_equal", "resumed results equal to the uninterrupted run / resumed", "count", ALL,
           ("L2", "G6")),
    Figure("durability", "io_silent_loss", "I/O-error injections with silent data loss", "count", ZERO, ("L3",),
           classes=("disk full", "I/O error")),
    Figure("durability", "full_disk_acked_lost", "acknowledged measurements lost when a real file system fills "
           "(tmpfs), reopened by a new process", "count", ZERO, ("L3", "L5"), classes=("store", "session run"),
           reasons={"session run": "the `session run` variant is in the long run (-m long)"}),
    Figure("durability", "full_disk_resumes_equal", "sessions stopped by a full file system and finished in a new process "
           "equal to the uninterrupted run / tried", "count", ALL, ("L2", "L3"), classes=("store", "session run"),
           reasons={"session run": "the `session run` variant is in the long run (-m long)"}),
    # --- log integrity (L5) ----------------------------------------------------------------------
    Figure("log_integrity", "tamper_detected", "flipped bits and edited rows that changed a stored measurement, "
           "detected at open / tried", "count", ALL, ("L5",), classes=("bit flip", "edited row", "deleted row")),
    Figure("log_integrity", "crafted_schema_refused", "crafted logs (trigger, view, extra table or index) refused "
           "before any write / tried", "count", ALL, ("L5",)),
    Figure("log_integrity", "readonly_opened", "read-only copies (read-only file system, without -wal/-shm) opened "
           "read-only for list, show and export / tried", "count", ALL, ("L5",)),
    Figure("log_integrity", "inputs_destroyed", "exports or figures that replaced, truncated or deleted the log, "
           "a file of it or an older output", "count", ZERO, ("L5", "C3")),
    Figure("log_integrity", "formula_cells_unescaped", "CSV text cells starting with = + - @ tab CR exported "
           "unescaped", "count", ZERO, ("L5",)),
    Figure("log_integrity", "killed_shown_running", "sessions killed with SIGKILL that `session list` shows as "
           "running", "count", ZERO, ("L2",)),
    # --- configuration and CLI (C1, C2) ------------------------------------------------------------
    Figure("config_cli", "configs_rejected", "malformed configs rejected before connecting to hardware / tried",
           "count", ALL, ("C1", "C2"),
           classes=("syntax error", "unknown key", "missing key", "wrong type", "non-finite", "negative or zero",
                    "alpha", "gamma", "batch", "grid", "zero-area region", "over a ceiling")),
    Figure("cli_fuzz", "cases", "command-line fuzz cases run (every command: numbers at and beyond each limit, "
           "NaN/inf, hostile files, crafted logs)", "count", Target("report", aim=Target("at_least", 300)), ("C1", "C2"),
           note="the default run takes a fixed sample of 30 cases; the long run (-m long) all of them"),
    Figure("cli_fuzz", "tracebacks", "fuzz cases that ended in a traceback", "count", ZERO, ("C1",)),
    Figure("cli_fuzz", "silent_acceptances", "fuzz cases that exited 0 (a bad input accepted)", "count", ZERO, ("C1", "C2")),
    Figure("cli_fuzz", "not_one_line", "fuzz failures not ending as one line on stderr with exit status 2", "count",
           ZERO, ("C1",)),
    Figure("cli_fuzz", "files_changed", "fuzz cases that changed a file or a log (scratch files hashed before and after)",
           "count", ZERO, ("C1", "L5")),
    Figure("cli_fuzz", "peak_memory", "peak resident memory of a process running fuzz cases (limit: 1 GiB)", "max",
           Target("within_limits"), ("C1",), unit="B", show="MiB"),
    # --- dashboard (D1) ---------------------------------------------------------------------------
    Figure("dashboard", "ingest_under_abuse", "samples lost while the live view is abused (reconnects, slow readers, "
           "malformed and huge requests)", "count", ZERO, ("D1",),
           note="the test prints the ingest rate under abuse beside the rate without it"),
    # --- traceability (computed by the plugin) ------------------------------------------------------
    Figure("traceability", "hazards_covered", "hazards H1-H6 with at least one passing test", "count", ALL),
    Figure("traceability", "cases_covered", "test cases P1-C3 with at least one passing test", "count", REPORT),
    Figure("traceability", "safety_branch_coverage", "branch coverage of the safety modules (limits, faults, FAULT state)",
           "max", REPORT, unit="", show="%"),
)

_BY_ID = {f.id: f for f in FIGURES}
if len(_BY_ID) != len(FIGURES):  # pragma: no cover - a catalog error
    raise RuntimeError("duplicate figure ids in the reliability catalog")


def figure(area: str, key: str) -> Figure:
    """The declared figure ``area/key``; ``KeyError`` naming the known ones otherwise."""
    try:
        return _BY_ID[f"{area}/{key}"]
    except KeyError:
        known = ", ".join(sorted(k for k in _BY_ID if k.startswith(area + "/"))) or ", ".join(sorted(_BY_ID))
        raise KeyError(f"no reliability figure {area}/{key}; known: {known}") from None


#: docs/requirements.md (hazards): each hazard and the test cases that control it.
HAZARDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "H1": ("probe pressed beyond its measurable range (hard stop)", ("R2", "P6", "R8")),
    "H2": ("motion outside the registered region or working volume (mm/m mix-up)", ("R1", "R4", "C1")),
    "H3": ("unexpected motion: a jump from stale or invalid state, or a speed above its limit", ("R3", "R5", "G5")),
    "H4": ("motion continues after the probe, robot or log is lost or faulted", ("P4", "R6", "R7", "L3")),
    "H5": ("a silently wrong result from NaN, garbage or constant data",
           ("P1", "P2", "P3", "P4", "P5", "P6", "P7", "G1", "G2", "G3", "G4", "G5", "G6")),
    "H6": ("measurements lost, duplicated or corrupted; a session that cannot be reproduced",
           ("P3", "L1", "L2", "L3", "L4", "L5", "C3")),
}  # fmt: skip

#: docs/requirements.md (test cases): the test cases.
CASES: tuple[str, ...] = (
    *(f"P{i}" for i in range(1, 8)),
    *(f"R{i}" for i in range(1, 9)),
    *(f"G{i}" for i in range(1, 7)),
    *(f"L{i}" for i in range(1, 6)),
    *(f"C{i}" for i in range(1, 4)),
    "D1",
)
NOT_APPLICABLE_CASES: dict[str, str] = {}

#: Source files of the safety logic whose branch coverage the summary reports, relative
#: to the ``palpate`` package: the limits and the controller's FAULT state machine, and
#: the probe watchdog that turns silence, loss and fault flags into a safe stop.
SAFETY_MODULES: tuple[str, ...] = ("robot/safety.py", "probe/sensor.py")


def hazards_of(ids: Iterable[str]) -> set[str]:
    """The hazards a test marked with ``ids`` traces to: the hazards named, and those the
    named test cases control. Unknown ids raise ``ValueError``."""
    out: set[str] = set()
    for i in ids:
        if i in HAZARDS:
            out.add(i)
        elif i in CASES or i in NOT_APPLICABLE_CASES:
            out.update(h for h, (_, cases) in HAZARDS.items() if i in cases)
        else:
            raise ValueError(f"unknown hazard or test case {i!r}: expected H1-H6 or one of {', '.join(CASES)}")
    return out
