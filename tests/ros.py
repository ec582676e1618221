"""A real ROS 1 master on 127.0.0.1 for the tests that talk ROS (the dVRK adapter's
contract, the lab run from the command line, bags recorded with Debian's rosbag).

No mocks: ``rosmaster --core`` in its own process on a free loopback port, with a
private ``ROS_HOME``, and the environment that points another process (or this one) at
it. Tests that need it skip with :func:`why_not`'s reason where ROS is not installed
(``.ci/install-ros.sh`` installs it).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

def why_not(*tools: str) -> str:
    """Why ROS tests needing ``tools`` (and rospy) cannot run here: a skip reason, or ""."""
    try:
        import rospy  # noqa: F401
    except ImportError as exc:
        return f"ROS 1 is not installed here: rospy not importable ({exc}); run .ci/install-ros.sh"
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        return f"ROS 1 is not installed here: {', '.join(missing)} not found; run .ci/install-ros.sh"
    return ""


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stop(p: subprocess.Popen[bytes]) -> None:
    """Terminate ``p``, killing it after 5 s."""
    p.terminate()
    try:
        p.wait(5)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


@contextmanager
def master(home: Path, extra_env: Mapping[str, str] | None = None, *, adopt: bool = False) -> Iterator[dict[str, str]]:
    """Run a ROS master on a free port of 127.0.0.1; yields the environment of a process
    that talks to it (palpate's ``src`` first on ``PYTHONPATH``, plus ``extra_env``).

    ``adopt``: also point this process at it (rospy reads the environment at its init).
    Raises ``RuntimeError`` if the master does not listen within 20 s.
    """
    port = free_port()
    env = {
        **os.environ,
        "ROS_MASTER_URI": f"http://127.0.0.1:{port}",
        "ROS_HOSTNAME": "127.0.0.1",
        "ROS_HOME": str(home),
        "ROS_LOG_DIR": str(home / "log"),
        "PYTHONPATH": os.pathsep.join([str(REPO / "src"), str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
        **(extra_env or {}),
    }
    env.pop("ROS_IP", None)
    proc = subprocess.Popen(["rosmaster", "--core", "-p", str(port)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                    break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("rosmaster did not start") from None
                time.sleep(0.05)
        if adopt:
            for k in ("ROS_MASTER_URI", "ROS_HOSTNAME", "ROS_HOME", "ROS_LOG_DIR"):
                os.environ[k] = env[k]
            os.environ.pop("ROS_IP", None)
        yield env
    finally:
        stop(proc)
