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

Every probe message is paired with the last pose received before it (bag receive
time, ns); probe messages before the first pose are left out. The pure-Python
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
    values: list[float] = []
    positions: list[tuple[float, float, float]] = []
    try:
        with AnyReader([p]) as reader:
            topics = {c.topic for c in reader.connections}
            for t in (pose_topic, probe_topic):
                if t not in topics:
                    raise DataError(f"{str(p)!r} has no topic {t!r}; it has {', '.join(sorted(topics)) or 'none'}")
            conns = [c for c in reader.connections if c.topic in (pose_topic, probe_topic)]
            last: tuple[float, float, float] | None = None
            for conn, _t, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.topic == pose_topic:
                    q = msg.pose.position
                    last = (float(q.x), float(q.y), float(q.z))
                elif last is not None:
                    values.append(_reading(msg))
                    positions.append(last)
    except DataError:
        raise
    except Exception as e:  # rosbags raises its own errors for damaged bags
        raise DataError(f"cannot read the bag {str(p)!r}: {e}") from e
    if not values:
        raise DataError(f"{str(p)!r}: no {probe_topic!r} message after a {pose_topic!r} pose")
    h = hashlib.sha256()
    for f in sorted(p.rglob("*")) if p.is_dir() else [p]:
        if f.is_file():
            h.update(f.read_bytes())
    return np.asarray(values, dtype=np.float64), np.asarray(positions, dtype=np.float64), h.hexdigest()
