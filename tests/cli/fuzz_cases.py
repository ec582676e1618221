"""The command-line fuzz cases: generated from the click command tree, so a new command
or option is fuzzed without editing this file, plus the hostile files and crafted logs
every reader meets, and the limit cases of docs/requirements.md ("Limits").

Every case is an input palpate must refuse: exit status 2, one line on stderr, no
traceback, no file changed. Numbers at and beyond each option's bounds (the bound
itself where it is open), NaN, infinities and overflowing literals for every numeric
option, a bogus value for every choice, hostile files for every argument or option that
names a file to read, crafted logs for every command that opens a session log.
"""

from __future__ import annotations

import json
import os
import random
from collections.abc import Iterator
from pathlib import Path

import click

from palpate.cli.main import main
from palpate.cli.options import Quantity

#: Arguments that make each command's other inputs valid (the fuzzed one is replaced).
BASE: dict[str, list[str]] = {
    "session export": ["s1"], "session show": ["s1"], "session resume": ["s1"], "session watch": ["s1", "--seconds", "0.1"],
    "session report": ["s1", "-o", "{S}/r.html"], "session import": ["example:disk"],
    "probe characterize": ["example:sweep-forward"], "probe calibrate": ["{S}/points.csv", "-o", "{S}/cal.json"],
    "probe stream": ["--port", "sim://", "--duration", "0.1"], "sweep": ["{S}/sweep.json"],
    "compare": ["-m", "evr", "-m", "ucb"],
}
#: Options whose value is written, never read: fuzzed only by the hand-picked cases below.
WRITTEN = {"--out", "--output", "-o", "--record", "--figure", "--results", "out_dir", "output", "record", "figure",
           "results_path"}
#: Options that take free text checked elsewhere (hand-picked cases below).
FREE_TEXT = {"--id", "--port", "--robot", "--recording", "--set", "--method", "-m", "--algorithm", "--tumor",
             "--scheduler", "--rows", "--case"}
#: Hostile-file classes no reader can take as text.
UNREADABLE = {"binary", "utf16", "latin1", "nul-text", "a-directory", "fifo", "/dev/zero", "deep-json"}
#: Commands that open a session log (``--db``) without creating one.
LOG_READERS = ("session list", "session show", "session export", "session resume", "session report", "session watch")


def commands(group: click.Group = main, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], click.Command]]:
    """Every leaf command of the tree, by its path of names."""
    ctx = click.Context(group)
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        if cmd is None:
            continue
        if isinstance(cmd, click.Group):
            yield from commands(cmd, (*path, name))
        else:
            yield (*path, name), cmd


def _num(x: float) -> str:
    return f"{x:.17g}"


def bad_values(param: click.Parameter) -> list[str]:
    """Values of ``param`` its type must refuse."""
    t = param.type
    out = ["nan", "inf", "-inf", "1e400", "abc", ""]
    if isinstance(t, Quantity):
        if t.min is not None:
            out += [_num(t.min - 1), _num(t.min - 1e-9 * max(1.0, abs(t.min)))] + ([_num(t.min)] if t.min_open else [])
        if t.max is not None:
            out += [_num(t.max * 10 + 1), _num(t.max + 1e-9 * max(1.0, abs(t.max)))] + ([_num(t.max)] if t.max_open else [])
        return out
    if isinstance(t, click.IntRange):
        out = ["nan", "1.5", "abc", "", "0x10"]
        if t.min is not None:
            out += [str(t.min - 1), str(t.min - 10**30)]
        if t.max is not None:
            out += [str(t.max + 1), str(t.max + 10**30)]
        return out
    if isinstance(t, click.FloatRange):
        out += [_num(t.min - 1)] if t.min is not None else []
        return out + ([_num(t.max + 1)] if t.max is not None else [])
    if isinstance(t, click.Choice):
        return ["bogus-choice", "", " " + str(t.choices[0])]
    return []


def hostile_files(scratch: Path) -> dict[str, str]:
    """Files palpate must refuse to read, by class; created under ``scratch``."""
    rnd = random.Random(11)
    files: dict[str, str] = {}

    def put(name: str, data: bytes | str) -> None:
        p = scratch / "hostile" / name
        p.parent.mkdir(exist_ok=True)
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
        files[name] = str(p)

    put("empty", b"")
    put("binary", bytes(rnd.randrange(256) for _ in range(8192)))
    put("utf16", "value,x_m\n1,2\n".encode("utf-16"))
    put("latin1", "value,x_m\n1\xe9,2\n".encode("latin-1"))
    put("nul-text", b"value,x_m\x00\n1,2\n")
    put("long-field", "value," + "9" * (200_000) + "\n")
    put("deep-json", "[" * 100_000 + "]" * 100_000)
    put("json-list", "[1, 2, 3]")
    put("json-nan", '{"a": NaN}')
    put("one-line", "hello")
    put("html", "<html><body>not data</body></html>")
    (scratch / "hostile" / "a-directory").mkdir(exist_ok=True)
    files["a-directory"] = str(scratch / "hostile" / "a-directory")
    files["missing"] = str(scratch / "hostile" / "missing.csv")
    if hasattr(os, "mkfifo"):
        fifo = scratch / "hostile" / "fifo"
        if not fifo.exists():
            os.mkfifo(fifo)
        files["fifo"] = str(fifo)
    if Path("/dev/zero").exists():
        files["/dev/zero"] = "/dev/zero"
    return files


def crafted_logs(scratch: Path) -> dict[str, str]:
    """Files named like session logs that are not palpate logs."""
    d = scratch / "logs"
    d.mkdir(exist_ok=True)
    rnd = random.Random(12)
    logs = {
        "random-bytes.db": bytes(rnd.randrange(256) for _ in range(8192)),
        "empty.db": b"",
        "text.db": b"this is not a database\n",
        "sqlite-header-only.db": b"SQLite format 3\x00" + bytes(84),
        "truncated-sqlite.db": b"SQLite format 3\x00\x10\x00\x01\x01\x00\x40\x20\x20" + bytes(4000),
    }
    out = {}
    for name, data in logs.items():
        (d / name).write_bytes(data)
        out[name] = str(d / name)
    (d / "dir.db").mkdir(exist_ok=True)
    out["dir.db"] = str(d / "dir.db")
    return out


def shape_files(scratch: Path) -> dict[str, str]:
    """Tumor files that are not usable shapes."""
    d = scratch / "shapes"
    d.mkdir(exist_ok=True)
    texts = {
        "nan.wkt": "POLYGON ((0 0, NaN 0, 10 10, 0 10, 0 0))",
        "inf.wkt": "POLYGON ((0 0, inf 0, 10 10, 0 10, 0 0))",
        "bowtie.wkt": "POLYGON ((10 10, 30 20, 30 10, 10 20, 10 10))",
        "point.wkt": "POINT (1 2)",
        "garbage.wkt": "POLYGON ((0 0, 1",
        "empty.wkt": "POLYGON EMPTY",
        "list.geojson": "[1, 2]",
        "no-coords.geojson": '{"type": "Polygon"}',
        "bad-coords.geojson": '{"type": "Polygon", "coordinates": [[1, 2]]}',
        "point.geojson": '{"type": "Point", "coordinates": [1, 2]}',
        "empty-fc.geojson": '{"type": "FeatureCollection", "features": []}',
        "deep.geojson": "[" * 100_000 + "]" * 100_000,
        "outside.wkt": "POLYGON ((0 0, 900 0, 900 900, 0 900, 0 0))",
    }
    out = {}
    for name, text in texts.items():
        (d / name).write_text(text)
        out[name] = str(d / name)
    (d / "not-an-image.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    out["not-an-image.png"] = str(d / "not-an-image.png")
    return out


def calibration_files(scratch: Path) -> dict[str, str]:
    """Calibration JSON files that look right but must be refused."""
    d = scratch / "calibrations"
    d.mkdir(exist_ok=True)
    good = {"format": "palpate.probe.calibration", "version": 1, "coefficients_m": [0.0, 1e-3], "origin_counts": 0.0,
            "segment_counts": 4096.0, "segment_m": 2e-3, "residual_rms_m": None, "residual_max_m": None, "n_points": 20,
            "note": ""}
    variants: dict[str, object] = {
        "other-format": {**good, "format": "something.else"}, "newer-version": {**good, "version": 99},
        "no-version": {k: v for k, v in good.items() if k != "version"},
        "no-coefficients": {k: v for k, v in good.items() if k != "coefficients_m"},
        "coefficients-text": {**good, "coefficients_m": "0, 1"}, "coefficients-empty": {**good, "coefficients_m": []},
        "coefficients-many": {**good, "coefficients_m": [0.0] * 50}, "coefficients-nested": {**good, "coefficients_m": [[0.0]]},
        "coefficient-huge": {**good, "coefficients_m": [0.0, 10**400]}, "coefficient-null": {**good, "coefficients_m": [None]},
        "segment-zero": {**good, "segment_counts": 0}, "segment-negative": {**good, "segment_m": -1},
        "origin-text": {**good, "origin_counts": "zero"}, "n-points-text": {**good, "n_points": "many"},
        "a-list": [good], "a-number": 3, "null": None,
    }
    out = {}
    for name, obj in variants.items():
        text = json.dumps(obj) if name != "coefficient-huge" else json.dumps(good).replace("[0.0, 0.001]", "[0.0, 1e400]")
        (d / f"{name}.json").write_text(text)
        out[name] = str(d / f"{name}.json")
    (d / "nan.json").write_text(json.dumps(good).replace("[0.0, 0.001]", "[NaN, 0.001]"))
    out["nan"] = str(d / "nan.json")
    return out


def generate(scratch: Path) -> list[list[str]]:
    """Every fuzz case (a list of command-line arguments), in a fixed order."""
    S = str(scratch)
    (scratch / "points.csv").write_text("position_m,counts\n" + "".join(f"{i * 1e-4},{i * 10}\n" for i in range(30)))
    (scratch / "sweep.json").write_text(json.dumps({"trials": [{"tumor": "disk", "seed": 1}]}))
    files = hostile_files(scratch)
    logs = crafted_logs(scratch)
    shapes = shape_files(scratch)
    db = ["--db", str(scratch / "fuzz.db")]
    cases: list[list[str]] = []

    def base(name: str) -> list[str]:
        return [a.replace("{S}", S) for a in BASE.get(name, [])]

    for path, cmd in commands():
        name = " ".join(path)
        extra = db if path[0] == "session" and "--db" not in base(name) else []
        for p in cmd.params:
            if isinstance(p, click.Option) and (p.is_flag or p.hidden or set(p.opts) & (WRITTEN | FREE_TEXT) or p.name in WRITTEN):
                continue
            if isinstance(p, click.Argument) or (isinstance(p, click.Option) and "--db" in p.opts):
                continue
            for v in bad_values(p):
                cases.append([*path, *base(name), *extra, p.opts[-1] if len(p.opts) == 1 else p.opts[0], v])
    # files palpate reads: every hostile file into every reader
    readers = {
        "simulate --tumor": lambda f: ["simulate", "--tumor", f, "--width", "50", "--height", "25"],
        "session import": lambda f: ["session", "import", f, *db],
        "probe characterize": lambda f: ["probe", "characterize", f],
        "probe calibrate": lambda f: ["probe", "calibrate", f, "-o", f"{S}/cal.json"],
        "probe stream --calibration": lambda f: ["probe", "stream", "--port", "sim://", "--duration", "0.1", "--calibration", f],
        "sweep": lambda f: ["sweep", f],
        "sweep --results": lambda f: ["sweep", f"{S}/sweep.json", "--results", f],
    }
    for reader, make in readers.items():
        for cls, f in files.items():
            if reader == "sweep --results" and cls not in UNREADABLE:
                continue  # a results file palpate cannot parse is cut back to its last whole line (resume)
            cases.append(make(f))
    for f in shapes.values():
        cases.append(readers["simulate --tumor"](f))
    for f in calibration_files(scratch).values():
        cases.append(readers["probe stream --calibration"](f))
    # crafted logs into every command that opens a log
    for cmd_name in LOG_READERS:
        args = cmd_name.split() + [a.replace("{S}", S) for a in BASE.get(cmd_name, [])]
        for f in [*logs.values(), files["binary"], files["a-directory"], files["missing"]]:
            cases.append([*args, "--db", f])
    for f in (logs["random-bytes.db"], logs["text.db"], logs["truncated-sqlite.db"], logs["dir.db"]):
        cases.append(["session", "run", "--iterations", "0", "--db", f])
        cases.append(["session", "import", "example:disk", "--db", f])
    cases.extend(limit_cases(scratch, db))
    return cases


def limit_cases(scratch: Path, db: list[str]) -> list[list[str]]:
    """The sizes and values docs/requirements.md names, at and beyond each limit."""
    S = str(scratch)
    sweeps = {
        "empty": {}, "repeats": {"base": {"tumor": "disk"}, "repeats": 10**8},
        "combinations": {"grid": {"noise": [0.01] * 3000, "bias": [0.0] * 3000}},
        "bogus-method": {"trials": [{"method": "bogus"}]}, "not-a-table": {"trials": [1, 2]},
        "bogus-key": {"nope": 1}, "grid-not-list": {"grid": {"noise": 0.1}}, "base-list": {"base": [1]},
        "huge-batch": {"trials": [{"tumor": "disk", "config": {"batch_size": 100_000}}]},
        "huge-iterations": {"base": {"tumor": "disk", "config": {"iterations": 10**8}}},
        "huge-n-initial": {"trials": [{"tumor": "disk", "config": {"n_initial": 10**6}}]},
        "nan-noise": {"trials": [{"tumor": "disk", "noise": "NaN"}]}, "huge-bias": {"trials": [{"tumor": "disk", "bias": 1e308}]},
    }
    out = []
    for name, cfg in sweeps.items():
        p = scratch / f"sweep-{name}.json"
        p.write_text(json.dumps(cfg))
        out.append(["sweep", str(p)])
    out += [
        ["session", "run", *db, "--grid", "5000"], ["session", "run", *db, "--grid", "100000"],
        ["session", "run", *db, "--grid", "250"], ["session", "run", *db, "--n-initial", "40000", "--grid", "300"],
        ["session", "run", *db, "--batch-size", "100000"], ["session", "run", *db, "--iterations", str(10**9)],
        ["session", "run", *db, "--spacing-mm", "1e-6"], ["session", "run", *db, "--spacing-mm", "1e-300"],
        ["session", "run", *db, "--bias", "1e308"], ["session", "run", *db, "--noise", "1e308"],
        ["session", "run", *db, "--seed", "-1"], ["session", "run", *db, "--position-error-mm", "nan"],
        ["session", "run", *db, "--position-error-mm", "-1"], ["session", "run", *db, "--width", "0", "--height", "0"],
        ["session", "run", *db, "--robot", "tcp://nowhere"], ["session", "run", *db, "--recording", "nosuch"],
        ["session", "run", *db, "--set", "nokey=1"], ["session", "run", *db, "--set", "batch_size=0"],
        ["simulate", "--batch-size", "100000"], ["simulate", "--n-initial", "1000000"],
        ["simulate", "--iterations", str(10**9)], ["simulate", "--bias", "1e308"], ["simulate", "--width", "0", "--height", "0"],
        ["simulate", "--figure", f"{S}/out.xyz"], ["simulate", "--figure", f"{S}/nodir/out.png"],
        ["simulate", "--tumor", "nosuch-phantom"], ["simulate", "--method", "bogus"], ["simulate", "--algorithm", "bogus"],
        ["simulate", "--set", "model.lengthscale=nan"], ["simulate", "--set", "iterations=-1"],
        ["demo", "--seed", "-1"], ["demo", "--method", "bogus"], ["table31", "--seed", "-1"], ["table32", "--seed", "-1"],
        ["table31", "--trials", str(10**9)], ["compare", "-m", "evr", "-m", "ucb", "--trials", str(10**9)],
        ["convergence", "--trials", str(10**9)], ["table32", "--grid", "5000"], ["table32", "--iterations", str(10**9)],
        ["table32", "--trials", str(10**9)], ["bench", "scale", "--seed", "-1"], ["bench", "sweep", "--trials", str(10**9)],
        ["probe", "stream", "--port", "sim://", "--duration", "-1"], ["probe", "stream", "--port", "sim://", "--duration", "nan"],
        ["probe", "stream", "--port", "sim://", "--duration", "0.1", "--record", f"{S}/nodir/r.csv"],
        ["probe", "stream", "--port", "nosuch://x", "--duration", "0.1"],
        ["probe", "characterize", "example:sweep-forward", "--um-per-unit", "-1"],
        ["probe", "characterize", "example:sweep-forward", "--um-per-unit", "0"],
        ["probe", "characterize", "example:sweep-forward", "--um-per-unit", "nan"],
        ["probe", "characterize", "example:nosuch"],
        ["probe", "calibrate", f"{S}/points.csv", "-o", f"{S}/nodir/cal.json"],
        ["session", "import", "example:nosuch", *db],
        ["--memory-budget-mb", "nan", "demo"], ["--memory-budget-mb", "1", "demo"],
        ["--memory-budget-mb", "16", "session", "run", *db],
        ["--memory-budget-mb", "16", "simulate", "--tumor", str(scratch / "points.csv"), "--width", "50", "--height", "25"],
    ]
    return out


def real_log_cases(scratch: Path) -> list[list[str]]:
    """Cases on a real session log whose stored spec was replaced by JSON nested 200,000
    deep (written with sqlite3, as a hostile editor would): every command that parses the
    spec must refuse it as one line."""
    import sqlite3

    from click.testing import CliRunner

    log = scratch / "logs" / "deep-spec.db"
    log.parent.mkdir(exist_ok=True)
    r = CliRunner().invoke(main, ["session", "run", "--db", str(log), "--iterations", "0", "--id", "deep"])
    assert r.exit_code == 0, r.output
    con = sqlite3.connect(log)
    try:
        with con:
            con.execute("UPDATE sessions SET spec = ? WHERE id = 'deep'", ("[" * 200_000 + "]" * 200_000,))
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    finally:
        con.close()
    db = ["--db", str(log)]
    return [["session", "list", *db], ["session", "show", "deep", *db], ["session", "resume", "deep", *db],
            ["session", "report", "deep", "-o", str(scratch / "r.html"), *db],
            ["session", "run", "--recording", "deep", *db]]
