"""Shared pytest setup for serl_ros.

- The repository root goes first on sys.path, so tests import ``serl_ros`` from this source tree (not from
  a colcon install/ that happens to be on PYTHONPATH).
- Every test session is isolated from other ROS traffic: localhost-only discovery, its own ROS_DOMAIN_ID
  (derived from the pid, so parallel runs on one machine do not collide) and ROS logs in a temporary
  folder instead of ~/.ros/log. Child processes started by tests inherit all three.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path[:1]:
    sys.path.insert(0, str(REPO_ROOT))

# ROS_DOMAIN_ID 1-101 isolate runs from each other; 0 is everyone's default, and 233+ kill the process.
DOMAIN_ID_MIN, DOMAIN_ID_MAX = 1, 101


def domain_id_for_pid(pid: int) -> int:
    """A ROS_DOMAIN_ID in 1..101 derived from ``pid``: two concurrent sessions rarely share one."""
    return DOMAIN_ID_MIN + pid % (DOMAIN_ID_MAX - DOMAIN_ID_MIN + 1)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root (the folder holding package.xml)."""
    return REPO_ROOT


@pytest.fixture(scope="session")
def ros_domain_id() -> int:
    """This session's ROS_DOMAIN_ID (1-101, from the pid; SERL_ROS_TEST_DOMAIN_ID overrides it).

    The autouse ``ros_test_env`` fixture already exports it as ROS_DOMAIN_ID; ask for this fixture when a
    test needs the number itself (e.g. to pass ``ROS_DOMAIN_ID`` to a child's environment explicitly).
    """
    override = os.environ.get("SERL_ROS_TEST_DOMAIN_ID")
    if override:
        value = int(override)
        if not DOMAIN_ID_MIN <= value <= DOMAIN_ID_MAX:
            raise pytest.UsageError(f"SERL_ROS_TEST_DOMAIN_ID={value} is outside {DOMAIN_ID_MIN}-{DOMAIN_ID_MAX}")
        return value
    return domain_id_for_pid(os.getpid())


@pytest.fixture(scope="session", autouse=True)
def ros_test_env(tmp_path_factory: pytest.TempPathFactory, ros_domain_id: int):
    """For the whole session: localhost-only discovery, this session's domain, ROS logs in a tmp dir."""
    log_dir = tmp_path_factory.mktemp("ros_log")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        mp.setenv("ROS_DOMAIN_ID", str(ros_domain_id))
        mp.setenv("ROS_LOG_DIR", str(log_dir))
        yield {"ROS_DOMAIN_ID": ros_domain_id, "ROS_LOG_DIR": log_dir}
