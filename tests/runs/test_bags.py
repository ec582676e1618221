"""Recordings from ROS bags: a simulated session published on the loopback ROS master,
recorded with rosbag, imported sample for sample; and bags written with rosbags."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from palpate.cli.session import session_group
from palpate.errors import DataError
from palpate.probe.recording import read_dvrk_sweep
from palpate.runs.bags import read_bag
from palpate.runs.examples import example_path
from palpate.runs.recordings import recording_from_arrays
from palpate.runs.store import SessionStore
from tests.conftest import REPO
from tests.ros import master, why_not


def _write_ros2_bag(path: Path, values: np.ndarray, positions: np.ndarray) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Pose, Wrench = ts.types["geometry_msgs/msg/PoseStamped"], ts.types["geometry_msgs/msg/WrenchStamped"]
    H, T = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    P, Q = ts.types["geometry_msgs/msg/Pose"], ts.types["geometry_msgs/msg/Point"]
    Quat, W = ts.types["geometry_msgs/msg/Quaternion"], ts.types["geometry_msgs/msg/Wrench"]
    V = ts.types["geometry_msgs/msg/Vector3"]
    with Writer(path, version=8) as w:
        cp = w.add_connection("/PSM1/measured_cp", Pose.__msgtype__, typestore=ts)
        cr = w.add_connection("/palp/reading", Wrench.__msgtype__, typestore=ts)
        for i, (v, (x, y, z)) in enumerate(zip(values, positions, strict=True)):
            t = 10**9 + i * 10**7
            h = H(stamp=T(sec=t // 10**9, nanosec=t % 10**9), frame_id="PSM1_base")
            pose = Pose(header=h, pose=P(position=Q(x=x, y=y, z=z), orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)))
            wr = Wrench(header=h, wrench=W(force=V(x=0.0, y=0.0, z=float(v)), torque=V(x=0.0, y=0.0, z=0.0)))
            w.write(cp, t, ts.serialize_cdr(pose, Pose.__msgtype__))
            w.write(cr, t + 1000, ts.serialize_cdr(wr, Wrench.__msgtype__))


def test_a_ros2_bag_reads_back_sample_for_sample(tmp_path: Path) -> None:
    sweep = read_dvrk_sweep(example_path("disk"))
    v, p = sweep.value[:300], sweep.position_m[:300]
    bag = tmp_path / "run"
    _write_ros2_bag(bag, v, p)
    values, positions, sha = read_bag(bag)
    assert np.array_equal(values, v) and np.array_equal(positions, p) and len(sha) == 64
    with pytest.raises(DataError, match="no topic '/nope'"):
        read_bag(bag, probe_topic="/nope")
    with pytest.raises(DataError, match="no such bag"):
        read_bag(tmp_path / "missing.bag")


@pytest.mark.long
@pytest.mark.skipif(bool(why_not("rosmaster", "rosbag")), reason=why_not("rosmaster", "rosbag"))
def test_a_recorded_bag_of_a_simulated_session_imports_to_its_log(tmp_path: Path) -> None:
    with master(tmp_path / "ros") as env:
        bag = tmp_path / "run.bag"
        recorder = subprocess.Popen(["rosbag", "record", "-O", str(bag), "/PSM1/measured_cp", "/palp/reading"], env=env,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            db = tmp_path / "log.db"
            node = subprocess.run([sys.executable, str(REPO / "tests" / "runs" / "ros_session_node.py"), str(db)], env=env,
                                  capture_output=True, text=True, timeout=240)
            assert node.returncode == 0, node.stderr[-2000:]
            sid, count = node.stdout.split()[1], int(node.stdout.split()[2])
        finally:
            recorder.send_signal(signal.SIGINT)
            recorder.wait(20)
    with SessionStore(db) as store:
        a = store.arrays(sid)
    ok = np.isfinite(a["value"])
    assert count == len(a["value"])
    values, positions, _ = read_bag(bag)
    assert np.array_equal(values, a["value"][ok])
    assert np.array_equal(positions, np.column_stack([a["x"], a["y"], a["z"]])[ok])
    r = CliRunner().invoke(session_group, ["import", "--db", str(tmp_path / "imp.db"), str(bag)])
    assert r.exit_code == 0, r.output
    own = recording_from_arrays("log", a["value"][ok], np.column_stack([a["x"], a["y"], a["z"]])[ok])
    with SessionStore(tmp_path / "imp.db") as store:
        from palpate.runs.recordings import recording_from_store

        imported = recording_from_store(store, r.output.split()[1].rstrip(":"))
    assert np.array_equal(imported.raw, own.raw) and np.allclose(imported.uv, own.uv, atol=1e-12)
    assert np.allclose(imported.values, own.values, atol=1e-9)
