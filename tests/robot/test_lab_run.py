"""``palpate session run --robot dvrk://PSM1 --probe <pty> --yes``, as a lab types it, on the
real stack the tests can start: a ROS 1 master on 127.0.0.1, the simulated PSM node
(``python -m palpate.robot.psm_sim``) with the simulated PALP on a pseudo-terminal
pressing a simulated phantom under the arm's tip, and palpate's CLI in its own process
(the dVRK adapter, the serial reader, the controller, the session log). No mocks.

The whole physical protocol (small: a 20 x 20 mm region, 9 initial points and 3 batches
of 5, at 15 mm/s) completes with the boundary error of the same run on ``sim://`` within
the noise; a fault injected on either side (the probe pushing past ``F_max``, the probe's
cable pulled, the arm in FAULT) ends in the safe stop, and the session log shows it.
Each run takes tens of seconds: the long run's (``-m long``, run by CI).
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from palpate.runs.store import SessionStore
from tests.ros import master, stop, why_not

REPO = Path(__file__).resolve().parents[2]

_WHY = why_not("rosmaster", "rostopic")

pytestmark = [
    pytest.mark.skipif(bool(_WHY), reason=_WHY),
    pytest.mark.long,
]

#: The region and the protocol of every run here (the CLI's options, mm and mm/s).
REGION = ["--width-mm", "20", "--height-mm", "20", "--grid", "40", "--tumor", "disk", "--area-cm2", "1.0"]
PROTOCOL = ["--n-initial", "9", "--iterations", "3", "--batch-size", "5", "--speed-mm-s", "15"]
ORIGIN_MM = "-10,-10,-100"
#: The arm, with the adapter waiting up to 2 s (not 0.5 s) for a move to report busy: the
#: simulated console shares 2 cores with the rest of the test run.
ROBOT = "dvrk://PSM1?busy_start_timeout=2"
#: How far apart the real-stack and simulated errors may be, percentage points of the
#: search area: the spread of this small protocol's error over noise seeds is about 1.
ERROR_TOLERANCE_PP = 3.0


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """A ROS master on 127.0.0.1 and the environment that points a process at it."""
    with master(tmp_path_factory.mktemp("ros_home"), {"OPENBLAS_NUM_THREADS": "1"}) as env:
        yield env


@pytest.fixture()
def bench(ros_env: dict[str, str], tmp_path: Path) -> Iterator[str]:
    """A fresh simulated PSM1 with its simulated PALP on a pty; yields the pty's path."""
    port_file = tmp_path / "palp.port"
    node = subprocess.Popen(
        [sys.executable, "-m", "palpate.robot.psm_sim", "PSM1", "--move-speed", "0.02", "--palp-port-file", str(port_file),
         "--palp-region-mm", "20,20", f"--palp-origin-mm={ORIGIN_MM}", "--palp-phantom", "disk", "--palp-area-cm2", "1.0"],
        env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 30
        while not port_file.exists():
            if node.poll() is not None or time.monotonic() > deadline:
                pytest.fail("the simulated PSM did not start its PALP")
            time.sleep(0.05)
        yield port_file.read_text()
    finally:
        stop(node)
        time.sleep(0.2)


@pytest.fixture(scope="module")
def calibration(tmp_path_factory: pytest.TempPathFactory) -> str:
    """The simulated PALP's calibration file, as the probe's CNC calibration writes it."""
    from palpate.probe.simulated import reference_calibration

    path = tmp_path_factory.mktemp("cal") / "palp-calibration.json"
    reference_calibration().save(path)
    return str(path)


def _palpate(env: dict[str, str], *args: str, timeout: float = 400) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "palpate", *args], env=env, stdin=subprocess.DEVNULL, capture_output=True,
                          text=True, timeout=timeout)


def _lab_run(env: dict[str, str], db: Path, pty: str, calibration: str, *extra: str) -> list[str]:
    return ["session", "run", "--db", str(db), "--robot", ROBOT, "--probe", pty, "--calibration", calibration,
            "--yes", f"--origin-mm={ORIGIN_MM}", *REGION, *PROTOCOL, *extra]


def _error(stdout: str) -> float:
    m = re.search(r"error ([0-9.]+) % of the search area", stdout)
    assert m, stdout
    return float(m.group(1))


def _one_session(db: Path) -> tuple[object, list[tuple[float, str, str]]]:
    with SessionStore(db, create=False, readonly=True) as store:
        (info,) = store.sessions()
        return info, store.events(info.id)


def test_lab_run_completes_with_the_simulated_error(ros_env: dict[str, str], bench: str, calibration: str, tmp_path: Path) -> None:
    # The PALP averages 50 samples at 300 Hz: its samples are told where the probe was at the
    # centre of that window (--lag filter), as a lab runs it.
    real = _palpate(ros_env, *_lab_run(ros_env, tmp_path / "lab.db", bench, calibration, "--lag", "filter"))
    assert real.returncode == 0, real.stderr
    assert "corner 0: x   -10.00  y   -10.00  z  -100.00" in real.stderr  # the plan, printed before motion
    assert "F_max" in real.stderr
    info, events = _one_session(tmp_path / "lab.db")
    assert info.status == "complete" and info.n_measurements > 80  # type: ignore[attr-defined]
    assert not [e for e in events if e[1] == "safe_stop"]
    sim = _palpate(ros_env, "session", "run", "--db", str(tmp_path / "sim.db"), f"--origin-mm={ORIGIN_MM}", "--tilt-deg", "0",
                   "--yaw-deg", "0", "--position-error-mm", "0", *REGION, *PROTOCOL)
    assert sim.returncode == 0, sim.stderr
    e_real, e_sim = _error(real.stdout), _error(sim.stdout)
    assert e_real < 10.0 and abs(e_real - e_sim) <= ERROR_TOLERANCE_PP, (e_real, e_sim)


def _run_with_fault(env: dict[str, str], args: list[str], *, after_acks: int = 0, hook: str | None = None) -> tuple[int, str]:
    """Run the CLI (printing ``ack SEQ``); after ``after_acks`` acknowledgements publish
    ``std_msgs/Empty`` on the simulated PSM's ``/PSM1/sim/<hook>``. Returns (status, stderr)."""
    p = subprocess.Popen([sys.executable, "-m", "palpate", *args, "--ack"], env=env, stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stderr is not None
    acks = 0
    pub = None
    try:
        for line in p.stdout:
            if line.startswith("ack "):
                acks += 1
                if hook is not None and pub is None and acks >= after_acks:
                    pub = subprocess.Popen(["rostopic", "pub", "-1", f"/PSM1/sim/{hook}", "std_msgs/Empty", "{}"], env=env,
                                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        rc = p.wait(120)
        err = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
        if pub is not None:
            pub.wait(30)
    return rc, err


def _safe_stop(db: Path) -> tuple[object, str]:
    info, events = _one_session(db)
    stops = [m for _, k, m in events if k == "safe_stop"]
    assert len(stops) == 1, events
    return info, stops[0]


def test_over_force_is_a_probe_fault_with_hold_and_retract(ros_env: dict[str, str], bench: str, calibration: str, tmp_path: Path) -> None:
    # Over the tumor the tip pushes about 0.2 N at 4 mm: an F_max of 0.1 N is passed there.
    rc, err = _run_with_fault(ros_env, _lab_run(ros_env, tmp_path / "f.db", bench, calibration, "--max-force-n", "0.1"))
    assert rc == 2 and "probe_force" in err
    info, stop = _safe_stop(tmp_path / "f.db")
    assert info.status == "interrupted" and info.reason.startswith("probe_force")  # type: ignore[attr-defined]
    assert stop.startswith("probe:") and "retract done" in stop, stop


def test_lost_probe_stops_safely_and_the_reconnect_is_bounded(ros_env: dict[str, str], bench: str, calibration: str, tmp_path: Path) -> None:
    rc, err = _run_with_fault(ros_env, _lab_run(ros_env, tmp_path / "l.db", bench, calibration), after_acks=5, hook="palp_unplug")
    assert rc == 2 and "probe_lost" in err
    info, stop = _safe_stop(tmp_path / "l.db")
    assert info.status == "interrupted" and info.n_measurements >= 5  # type: ignore[attr-defined]
    assert stop.startswith("probe:") and "retract done" in stop, stop
    _, events = _one_session(tmp_path / "l.db")
    (msg,) = [m for _, k, m in events if k == "probe_reconnect"]
    assert "did not come back" in msg


def test_arm_fault_holds_and_sends_nothing_more(ros_env: dict[str, str], bench: str, calibration: str, tmp_path: Path) -> None:
    rc, err = _run_with_fault(ros_env, _lab_run(ros_env, tmp_path / "r.db", bench, calibration), after_acks=5, hook="fault")
    assert rc == 2 and "FAULT" in err
    info, stop = _safe_stop(tmp_path / "r.db")
    assert info.status == "interrupted" and info.reason.startswith("robot_fault")  # type: ignore[attr-defined]
    assert stop.startswith("robot:") and "retract none" in stop, stop
