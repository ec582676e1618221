"""A simulated session's samples on ROS 1 topics, as a dVRK lab records them.

:class:`RosSamplePublisher` publishes, for every sample, the measured tool-tip pose on
``NS/measured_cp`` (``geometry_msgs/PoseStamped``, the dVRK console's topic) and the
probe's reading on ``probe_topic`` (default ``/palp/reading``,
``geometry_msgs/WrenchStamped`` with the reading in ``wrench.force.z``), both stamped
with the sample's time, so a ``rosbag record`` of the two topics holds the session
sample for sample (:func:`palpate.runs.bags.read_bag` pairs them by stamp). Needs ROS 1's
``rospy`` (not on PyPI; see ``docs/robot.md``) and a running master.
"""

from __future__ import annotations

import time
from typing import Any

from palpate.errors import RobotError

__all__ = ["DEFAULT_PROBE_TOPIC", "RosSamplePublisher"]

DEFAULT_PROBE_TOPIC = "/palp/reading"


class RosSamplePublisher:
    """Publish samples (``palpate.robot.safety.Sample``) on ``ns``'s pose topic and
    ``probe_topic``; ``frame_id`` is the robot's base frame."""

    def __init__(self, *, ns: str = "/PSM1", probe_topic: str = DEFAULT_PROBE_TOPIC, frame_id: str = "PSM1_base", queue_size: int = 10000) -> None:
        try:
            import rospy
            from geometry_msgs.msg import PoseStamped, WrenchStamped
        except ImportError as e:  # pragma: no cover - depends on the installation
            raise RobotError("publishing on ROS needs ROS 1's rospy (see docs/robot.md)") from e
        self._rospy = rospy
        self._Pose, self._Wrench = PoseStamped, WrenchStamped
        self.frame_id = frame_id
        self.pose = rospy.Publisher(ns.rstrip("/") + "/measured_cp", PoseStamped, queue_size=queue_size)
        self.probe = rospy.Publisher(probe_topic, WrenchStamped, queue_size=queue_size)
        self.count = 0

    def wait_for_subscribers(self, n: int = 1, timeout: float = 10.0) -> None:
        """Block until both topics have ``n`` subscribers (a recorder), or raise."""
        t_end = time.monotonic() + timeout
        while self.pose.get_num_connections() < n or self.probe.get_num_connections() < n:
            if time.monotonic() > t_end:
                raise RobotError(f"no subscriber to {self.pose.name} and {self.probe.name} within {timeout:.1f} s")
            time.sleep(0.05)

    def __call__(self, sample: Any) -> None:
        stamp = self._rospy.Time.from_sec(1.0 + float(sample.t))
        pose = self._Pose()
        pose.header.stamp, pose.header.frame_id, pose.header.seq = stamp, self.frame_id, int(sample.seq)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(c) for c in sample.position)
        pose.pose.orientation.w = 1.0
        w = self._Wrench()
        w.header.stamp, w.header.frame_id, w.header.seq = stamp, self.frame_id, int(sample.seq)
        w.wrench.force.z = float(sample.value)
        self.pose.publish(pose)
        self.probe.publish(w)
        self.count += 1
