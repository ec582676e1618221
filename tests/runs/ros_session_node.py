"""A simulated raster session publishing its samples on ROS (run by tests/runs/test_bags.py).

argv: DB_PATH. Waits for a recorder on both topics, runs the session into the log,
prints ``session ID N``."""

from __future__ import annotations

import sys
import time

import rospy

from palpate.robot.ros_probe import RosSamplePublisher
from palpate.runs.runner import execute, start_run
from palpate.runs.spec import RunSpec, TissueSpec
from palpate.runs.store import SessionStore


def main() -> None:
    rospy.init_node("palpate_sim_session", anonymous=True, disable_signals=True)
    pub = RosSamplePublisher()
    pub.wait_for_subscribers(timeout=20.0)
    time.sleep(0.5)
    spec = RunSpec(protocol="raster", width=24e-3, height=16e-3, nx=24, ny=16, tissue=TissueSpec(area=0.5e-4))
    with SessionStore(sys.argv[1]) as store:
        sid = start_run(store, spec)
        execute(store, sid, on_sample=pub)
    time.sleep(1.0)  # let the recorder take the last messages
    print(f"session {sid} {pub.count}", flush=True)


if __name__ == "__main__":
    main()
