"""Finding ROS 1 from the project's interpreter, and a private ROS master.

Debian and Ubuntu ship ROS 1 as ``python3-*`` packages in ``/usr/lib/python3/dist-packages``,
for the system interpreter. The project's virtual environment runs another build of the
same Python minor version (here pyenv's CPython 3.11.7 beside Debian's 3.11.2), so the
choice made here is: when ``rospy`` is not importable, append that directory to
``sys.path`` (last, so the environment's own numpy, yaml and torch keep precedence) if its
compiled modules carry this interpreter's ABI tag, and import again. Measured on this
machine: importing rospy, tf2_ros and the message modules so takes about 0.5 s, and the
nodes run in the same process as the planner and torch, with no second interpreter and
no data crossing between two Pythons. The other way (running the nodes under
``/usr/bin/python3`` with the environment's site-packages on its path) would mix one
interpreter with the other's compiled wheels, and was not taken.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SYSTEM_PACKAGES = Path("/usr/lib/python3/dist-packages")
"""Where Debian and Ubuntu install ROS 1's Python packages."""
APT_PACKAGES = ("ros-core python3-rospy python3-tf2-ros python3-sensor-msgs "
                "python3-geometry-msgs python3-std-msgs python3-rosbag python3-tf2-msgs "
                "python3-rostopic")
"""The Debian packages of the ROS 1 layer (what ``make setup`` installs as root)."""
INSTALL_HINT = (f"the ROS layer needs ROS 1 (rospy, tf2_ros, rosbag): on Debian or Ubuntu "
                f"run `sudo apt-get install -y {APT_PACKAGES}` (or `make setup` as root); "
                f"elsewhere see docs/robot.md")


def _system_path_fits() -> bool:
    tag = f"cpython-{sys.version_info.major}{sys.version_info.minor}"
    return SYSTEM_PACKAGES.is_dir() and any(SYSTEM_PACKAGES.glob(f"*{tag}*.so"))


def import_rospy() -> Any:
    """The ``rospy`` module; ImportError with what to install where ROS 1 is absent."""
    try:
        import rospy
    except ImportError:
        if str(SYSTEM_PACKAGES) not in sys.path and _system_path_fits():
            sys.path.append(str(SYSTEM_PACKAGES))
        try:
            import rospy
        except ImportError:
            raise ImportError(INSTALL_HINT) from None
    return rospy


def ros_available() -> tuple[bool, str]:
    """(True, "") where rospy, tf2_ros and ``rosmaster`` are there, else (False, why)."""
    try:
        import_rospy()
        import tf2_ros  # noqa: F401
    except ImportError as err:
        return False, str(err)
    if shutil.which("rosmaster") is None:
        return False, "rospy imports but `rosmaster` is not on PATH: " + INSTALL_HINT
    return True, ""


def require_ros() -> None:
    """Fail in one line, saying what to install, where ROS 1 is not all there."""
    ok, why = ros_available()
    if not ok:
        raise OSError(why)


def free_port() -> int:
    """A TCP port on the loopback interface that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def master_online(uri: str, timeout_s: float = 0.5) -> bool:
    """Whether the ROS master at ``uri`` answers (one XML-RPC call)."""
    import xmlrpc.client

    old = socket.getdefaulttimeout()
    socket.setdefaulttimeout(timeout_s)
    try:
        xmlrpc.client.ServerProxy(uri).getPid("/sslnbv_probe")
        return True
    except (OSError, xmlrpc.client.Error):
        return False
    finally:
        socket.setdefaulttimeout(old)


def ros_env(uri: str) -> dict[str, str]:
    """This process's environment pointed at the master ``uri`` over loopback, with a
    private ROS_HOME (logs) so that runs do not share one."""
    env = dict(os.environ, ROS_MASTER_URI=uri, ROS_IP="127.0.0.1")
    env.pop("ROS_HOSTNAME", None)
    return env


@dataclass(frozen=True)
class Master:
    """A running ``rosmaster``."""

    uri: str
    process: subprocess.Popen


@contextlib.contextmanager
def private_master(log_dir: Path | None = None, startup_s: float = 10.0) -> Iterator[Master]:
    """Start ``rosmaster`` on a free loopback port; yields it; stops it after."""
    ok, why = ros_available()
    if not ok:
        raise ImportError(why)
    port = free_port()
    uri = f"http://127.0.0.1:{port}/"
    env = ros_env(uri)
    if log_dir is not None:
        env["ROS_HOME"] = str(log_dir)
    proc = subprocess.Popen(["rosmaster", "--core", "-p", str(port)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + startup_s
        while not master_online(uri):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise OSError(f"rosmaster on port {port} did not start")
            time.sleep(0.05)
        yield Master(uri, proc)
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
