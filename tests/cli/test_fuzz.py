"""The command-line fuzz suite: every command refuses every hostile input as one line.

The cases (tests/cli/fuzz_cases.py) are generated from the click command tree, so a new
command or option is fuzzed without editing them: numbers at and beyond each limit,
NaN/inf, hostile files of every kind palpate reads, crafted logs. Each must end with
exit status 2, exactly one line on stderr, no traceback, no file changed under the
scratch folder (every log hashed before and after).

How they run: a subprocess start costs about a second on 2 cores, so several hundred
cases as separate processes would take many minutes. They run instead in ONE child
process (tests/cli/fuzz_worker.py) through click's CliRunner, started with an
address-space limit (``resource.RLIMIT_AS``, 1.5 GiB) so an input that escaped the
memory budget fails the case with MemoryError, and the child's peak resident memory is
recorded against 1 GiB. The whole set (several hundred cases) is in the long run; the
default run takes a fixed sample of about 30. A few cases also run as their own
process, to check the real exit status and stderr of ``python -m palpate``.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from tests.cli.fuzz_cases import generate

resource = pytest.importorskip("resource", reason="the memory limit of the children needs the POSIX resource module")

REPO = Path(__file__).resolve().parents[2]
#: Address space of the child processes, bytes.
AS_LIMIT = 3 << 29
#: Peak resident memory a fuzz process may reach, bytes.
RSS_LIMIT = 1 << 30
#: Cases of the default run.
SAMPLE = 30

pytestmark = pytest.mark.hazard("C1")


def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT, AS_LIMIT))


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "src"), str(REPO)]), "OPENBLAS_NUM_THREADS": "1",
            "PALPATE_MEMORY_BUDGET_MB": "", "PALPATE_PROGRESS": ""}


def _run_cases(scratch: Path, cases: list[list[str]]) -> list[dict]:
    p = subprocess.run([sys.executable, "-m", "tests.cli.fuzz_worker", str(scratch)], input=json.dumps(cases),
                       capture_output=True, text=True, env=_env(), preexec_fn=_limit, cwd=REPO, timeout=3000)
    reports = [json.loads(line[5:]) for line in p.stdout.splitlines() if line.startswith("FUZZ ")]
    assert p.returncode == 0 and len(reports) == len(cases), (p.returncode, len(reports), len(cases), p.stderr[-3000:])
    return reports


def _judge(reports: list[dict], reliability, scratch: Path) -> None:  # type: ignore[no-untyped-def]
    tracebacks = [r for r in reports if r["escaped"] or "Traceback" in r["stdout"] + r["stderr"]]
    accepted = [r for r in reports if r["exit"] == 0]
    not_one = [r for r in reports if r not in tracebacks and r not in accepted and not (
        r["exit"] == 2 and r["stderr"].strip().startswith("Error: ") and "\n" not in r["stderr"].strip())]
    changed = [r for r in reports if r["changed"]]
    peak = max(r["maxrss"] for r in reports)
    reliability.record("cli_fuzz", "cases", len(reports))
    reliability.record("cli_fuzz", "tracebacks", len(tracebacks), of=len(reports))
    reliability.record("cli_fuzz", "silent_acceptances", len(accepted), of=len(reports))
    reliability.record("cli_fuzz", "not_one_line", len(not_one), of=len(reports))
    reliability.record("cli_fuzz", "files_changed", len(changed), of=len(reports))
    reliability.record("cli_fuzz", "peak_memory", peak, limit=RSS_LIMIT)

    def show(rs: list[dict]) -> list[str]:
        return [" ".join(r["args"]).replace(str(scratch), "S") + " :: " + (r["traceback"] or r["stderr"])[-300:]
                for r in rs[:10]]

    assert not tracebacks, show(tracebacks)
    assert not accepted, show(accepted)
    assert not not_one, show(not_one)
    assert not changed, [(" ".join(r["args"]), r["changed"]) for r in changed[:10]]
    assert peak <= RSS_LIMIT, peak


@pytest.mark.long
def test_every_generated_case_is_refused_as_one_line(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    from tests.cli.fuzz_cases import real_log_cases

    cases = generate(tmp_path) + real_log_cases(tmp_path)
    assert len(cases) >= 300, len(cases)
    _judge(_run_cases(tmp_path, cases), reliability, tmp_path)


def test_a_sample_of_the_cases_is_refused_as_one_line(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    cases = generate(tmp_path)
    sample = random.Random(7).sample(cases, SAMPLE)
    _judge(_run_cases(tmp_path, sample), reliability, tmp_path)


def test_the_generator_covers_every_command(tmp_path: Path) -> None:
    from tests.cli.fuzz_cases import commands

    cases = generate(tmp_path)
    flat = {" ".join(c) for c in cases}
    for path, cmd in commands():
        name = " ".join(path)
        fuzzable = [p for p in cmd.params if getattr(p, "type", None) is not None and not getattr(p, "is_flag", False)]
        if fuzzable:
            assert any(f.startswith(name + " ") or f" {name} " in f" {f}" for f in flat), name


HOSTILE_PROCESS = [
    ["simulate", "--tumor", "/dev/zero", "--width", "50", "--height", "25"],
    ["session", "run", "--grid", "5000", "--db", "{S}/s.db"],
    ["simulate", "--tumor", "{S}/big.png"],
]


@pytest.mark.long
@pytest.mark.parametrize("args", HOSTILE_PROCESS, ids=[" ".join(a[:3]) for a in HOSTILE_PROCESS])
def test_hostile_inputs_as_separate_processes(tmp_path: Path, args: list[str]) -> None:
    if "/dev/zero" in args and not Path("/dev/zero").exists():
        pytest.skip("/dev/zero is a Linux/Unix device; the regular-file check is tested with a FIFO elsewhere")
    if any("big.png" in a for a in args):
        from PIL import Image

        Image.new("1", (12000, 12000)).save(tmp_path / "big.png")  # 144 Mpx in a small file
    argv = [a.replace("{S}", str(tmp_path)) for a in args]
    r = subprocess.run([sys.executable, "-m", "palpate", *argv], capture_output=True, text=True, env=_env(),
                       preexec_fn=_limit, cwd=tmp_path, timeout=120)
    err = r.stderr.strip()
    assert r.returncode == 2 and err.startswith("Error: ") and "\n" not in err, (r.returncode, r.stderr[-2000:])
    assert "memory budget" in err or "regular file" in err, err
    assert not (tmp_path / "s.db").exists()


def test_figure_without_the_plot_extra_is_refused_before_the_run(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from click.testing import CliRunner

    from palpate.cli.main import main

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now fails
    r = CliRunner().invoke(main, ["simulate", "--figure", str(tmp_path / "f.png")])
    assert r.exit_code == 2 and "[plot]" in r.stderr and r.stderr.count("\n") == 1, r.output
    assert not (tmp_path / "f.png").exists()


@pytest.mark.long
def test_demo_without_the_plot_extra_prints_its_result(tmp_path: Path) -> None:
    code = "import sys; sys.modules['matplotlib'] = None; from palpate.cli.main import main; main(['demo', '--out', sys.argv[1]])"
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "out")], capture_output=True, text=True, env=_env(),
                       cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "boundary error" in r.stdout and "[plot]" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out" / "demo.png").exists()


#: The largest sizes the default budget accepts, run for real: each must stay within 1 GiB.
LARGEST_ACCEPTED = [
    ["session", "run", "--grid", "207", "--db", "{S}/s.db"],
    ["simulate", "--batch-size", "250", "--iterations", "1"],
]


@pytest.mark.long
@pytest.mark.parametrize("args", LARGEST_ACCEPTED, ids=[" ".join(a[:3]) for a in LARGEST_ACCEPTED])
def test_the_largest_accepted_sizes_stay_within_1_gib(tmp_path: Path, args: list[str], reliability) -> None:  # type: ignore[no-untyped-def]
    argv = [a.replace("{S}", str(tmp_path)) for a in args]
    code = ("import resource, sys, runpy; sys.argv = ['palpate', *sys.argv[1:]]\n"
            "try:\n    runpy.run_module('palpate', run_name='__main__')\n"
            "finally:\n    print('MAXRSS', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, env=_env(),
                       preexec_fn=_limit, cwd=tmp_path, timeout=1200)
    assert r.returncode == 0, r.stderr[-2000:]
    peak = int(r.stderr.rsplit("MAXRSS", 1)[1].split()[0])
    reliability.record("cli_fuzz", "peak_memory", peak, limit=RSS_LIMIT)
    assert peak <= RSS_LIMIT, peak


@pytest.mark.parametrize("args", [
    ["probe", "stream", "--port", "sim://", "--duration", "0.2", "--record", "/dev/full"],
    ["probe", "calibrate", "{S}/points.csv", "-o", "/dev/full", "--degree", "1", "--max-rms-um", "1000"],
], ids=["stream --record", "calibrate -o"])
def test_a_full_disk_under_an_output_is_one_line(tmp_path: Path, args: list[str]) -> None:
    if not Path("/dev/full").exists():
        pytest.skip("/dev/full (a device whose writes fail with ENOSPC) exists on Linux only")
    from click.testing import CliRunner

    from palpate.cli.main import main

    (tmp_path / "points.csv").write_text("position_m,counts\n" + "".join(f"{i * 1e-4},{i * 204.8}\n" for i in range(60)))
    r = CliRunner().invoke(main, [a.replace("{S}", str(tmp_path)) for a in args])
    err = r.stderr.strip()
    assert r.exit_code == 2 and err.startswith("Error: ") and "\n" not in err and "No space" in err, (r.exit_code, r.output)
