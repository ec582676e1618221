"""Sliding recordings from ROS 1 and ROS 2 bags (the ``[ros]`` extra: ``rosbags``).

A dVRK lab records the arm's measured tool-tip pose and the probe's reading:

=========================  =================================  =======================
topic (default)            type                               used
=========================  =================================  =======================
``/PSM1/measured_cp``      ``geometry_msgs/PoseStamped``      position (m)
``/palp/reading``          ``std_msgs/Float64``               the reading (its
                           (or ``geometry_msgs/WrenchStamped`` ``data``; of a wrench,
                           or any message with ``data``)      ``force.z``)
=========================  =================================  =======================

Every probe message is paired with the last pose stamped at or before it (header
stamps; the bag's receive times when the probe message has no header); readings
before the first pose, and non-finite ones (out of contact), are left out. The pure-Python
``rosbags`` reader needs no ROS installation.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from palpate.errors import ConfigError, DataError

__all__ = ["DEFAULT_POSE_TOPIC", "DEFAULT_PROBE_TOPIC", "is_bag", "read_bag"]

DEFAULT_POSE_TOPIC = "/PSM1/measured_cp"
DEFAULT_PROBE_TOPIC = "/palp/reading"

F64 = NDArray[np.float64]


def is_bag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a ROS 1 bag (``.bag``) or a ROS 2 bag folder (``metadata.yaml``)."""
    p = Path(path)
    return p.suffix == ".bag" or (p.is_dir() and (p / "metadata.yaml").is_file())


def _reading(msg: Any) -> float:
    if hasattr(msg, "wrench"):
        return float(msg.wrench.force.z)
    if hasattr(msg, "data"):
        return float(msg.data)
    raise DataError(f"probe messages of type {type(msg).__name__} carry no reading (expected std_msgs/Float64 or geometry_msgs/WrenchStamped)")


def read_bag(path: str | os.PathLike[str], *, pose_topic: str = DEFAULT_POSE_TOPIC, probe_topic: str = DEFAULT_PROBE_TOPIC) -> tuple[F64, F64, str]:
    """``(values (n,), positions (n, 3) m, sha256)`` of the bag at ``path``."""
    try:
        from rosbags.highlevel import AnyReader
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise ConfigError("reading ROS bags needs the rosbags library: pip install 'palpate[ros]'") from e
    p = Path(path)
    if not p.exists():
        raise DataError(f"no such bag: {str(p)!r}")
    poses: list[tuple[int, float, float, float]] = []
    readings: list[tuple[int, float]] = []
    try:
        with AnyReader([p]) as reader:
            topics = {c.topic for c in reader.connections}
            for t in (pose_topic, probe_topic):
                if t not in topics:
                    raise DataError(f"{str(p)!r} has no topic {t!r}; it has {', '.join(sorted(topics)) or 'none'}")
            conns = [c for c in reader.connections if c.topic in (pose_topic, probe_topic)]
            stamped = True
            for conn, t_ns, raw in reader.messages(connections=conns):
                msg: Any = reader.deserialize(raw, conn.msgtype)
                header = getattr(msg, "header", None)
                stamped = stamped and header is not None
                key = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec) if header is not None else int(t_ns)
                if conn.topic == pose_topic:
                    q = msg.pose.position
                    poses.append((key, float(q.x), float(q.y), float(q.z)))
                else:
                    readings.append((key, _reading(msg)))
            if not stamped:  # a reading without a header: pair by the bag's receive times
                raise _Unstamped
        values, positions = _pair(poses, readings)
    except _Unstamped:
        values, positions = _read_by_receive_time(p, pose_topic, probe_topic)
    except DataError:
        raise
    except Exception as e:  # rosbags raises its own errors for damaged bags
        raise DataError(f"cannot read the bag {str(p)!r}: {e}") from e
    if not len(values):
        raise DataError(f"{str(p)!r}: no {probe_topic!r} message after a {pose_topic!r} pose")
    h = hashlib.sha256()
    for f in sorted(p.rglob("*")) if p.is_dir() else [p]:
        if f.is_file():
            h.update(f.read_bytes())
    return values, positions, h.hexdigest()


class _Unstamped(Exception):
    pass


def _pair(poses: list[tuple[int, float, float, float]], readings: list[tuple[int, float]]) -> tuple[F64, F64]:
    """Each finite reading with the last pose stamped at or before it."""
    if not poses or not readings:
        return np.zeros(0), np.zeros((0, 3))
    P = np.asarray(sorted(poses, key=lambda r: r[0]), dtype=np.float64)
    R = np.asarray(sorted(readings, key=lambda r: r[0]), dtype=np.float64)
    tp = np.asarray([r[0] for r in sorted(poses, key=lambda r: r[0])], dtype=np.int64)
    tr = np.asarray([r[0] for r in sorted(readings, key=lambda r: r[0])], dtype=np.int64)
    i = np.searchsorted(tp, tr, side="right") - 1
    ok = (i >= 0) & np.isfinite(R[:, 1])
    return R[ok, 1], P[i[ok], 1:]


def _read_by_receive_time(p: Path, pose_topic: str, probe_topic: str) -> tuple[F64, F64]:
    from rosbags.highlevel import AnyReader

    poses: list[tuple[int, float, float, float]] = []
    readings: list[tuple[int, float]] = []
    with AnyReader([p]) as reader:
        conns = [c for c in reader.connections if c.topic in (pose_topic, probe_topic)]
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == pose_topic:
                q = msg.pose.position
                poses.append((int(t_ns), float(q.x), float(q.y), float(q.z)))
            else:
                readings.append((int(t_ns), _reading(msg)))
    return _pair(poses, readings)
