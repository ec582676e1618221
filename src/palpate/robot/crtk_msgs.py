"""The two ``crtk_msgs`` message types the dVRK adapter needs, generated at run time.

Debian packages rospy, ``std_msgs`` and ``geometry_msgs`` but not ``crtk_msgs``; these
definitions are those of ``crtk_msgs`` (``operating_state.msg``, ``StringStamped.msg``),
turned into message classes by genpy, so their md5 sums match a dVRK's and the adapter
talks to a real console unchanged. Where a ``crtk_msgs`` package is installed (a
catkin workspace), it is used instead. Imports rospy: only the dVRK backend imports this.
"""

from __future__ import annotations

from typing import Any

__all__ = ["operating_state", "StringStamped"]

_HEADER = """================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id
"""

OPERATING_STATE_MSG = """std_msgs/Header header
string state
bool is_homed
bool is_busy
"""

STRING_STAMPED_MSG = """std_msgs/Header header
string string
"""


def _load() -> tuple[Any, Any]:
    try:  # a real crtk_msgs package wins
        from crtk_msgs.msg import StringStamped as SS
        from crtk_msgs.msg import operating_state as OS

        return OS, SS
    except ImportError:
        pass
    from genpy.dynamic import generate_dynamic

    os_cls = generate_dynamic("crtk_msgs/operating_state", OPERATING_STATE_MSG + _HEADER)["crtk_msgs/operating_state"]
    ss_cls = generate_dynamic("crtk_msgs/StringStamped", STRING_STAMPED_MSG + _HEADER)["crtk_msgs/StringStamped"]
    return os_cls, ss_cls


operating_state, StringStamped = _load()
