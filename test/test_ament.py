"""serl_ros.ament and scripts/ros2run look executables up the way `ros2 run` does (fake prefixes, no build)."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from serl_ros import ament

REPO_ROOT = Path(__file__).resolve().parent.parent
ROS2RUN = REPO_ROOT / "scripts" / "ros2run"


def _make_prefix(root: Path, package: str, executables: dict[str, str]) -> Path:
    """A minimal install prefix: the ament index marker and lib/<package>/<exe> files."""
    prefix = root / package
    marker = prefix / "share/ament_index/resource_index/packages" / package
    marker.parent.mkdir(parents=True)
    marker.write_text("")
    for rel, body in executables.items():
        path = prefix / "lib" / package / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(body)
        path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return prefix


ECHO = "#!/bin/sh\nprintf '%s\\n' \"$0\" \"$@\"\n"


@pytest.fixture
def prefix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    p = _make_prefix(tmp_path, "fake_pkg", {"echo_args": ECHO, "sub/deep_exe": ECHO, ".hidden/secret": ECHO})
    (p / "lib/fake_pkg/not_executable").write_text("data\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(p))
    return p


def test_find_executable(prefix: Path):
    assert ament.find_executable("fake_pkg", "echo_args") == prefix / "lib/fake_pkg/echo_args"
    assert ament.find_executable("fake_pkg", "deep_exe") == prefix / "lib/fake_pkg/sub/deep_exe"
    assert ament.ros2_run_argv("fake_pkg", "echo_args", ["a", "b c"]) == [
        str(prefix / "lib/fake_pkg/echo_args"), "a", "b c",
    ]  # fmt: skip


def test_missing_executable_lists_existing(prefix: Path):
    with pytest.raises(ament.ExecutableNotFound) as info:
        ament.find_executable("fake_pkg", "nope")
    message = str(info.value)
    assert "echo_args" in message and "deep_exe" in message
    assert "secret" not in message and "not_executable" not in message
    with pytest.raises(ament.ExecutableNotFound):
        ament.find_executable("fake_pkg", "not_executable")


def test_duplicate_executable_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    p = _make_prefix(tmp_path, "dup_pkg", {"exe": ECHO, "sub/exe": ECHO})
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(p))
    with pytest.raises(ament.MultipleExecutables):
        ament.find_executable("dup_pkg", "exe")


@pytest.mark.parametrize("value", [None, "", "/nonexistent/prefix"])
def test_missing_package_says_how_to_build(monkeypatch: pytest.MonkeyPatch, value):
    if value is None:
        monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    else:
        monkeypatch.setenv("AMENT_PREFIX_PATH", value)
    with pytest.raises(ament.PackageNotFound, match="colcon build.*install/setup.bash"):
        ament.find_executable("fake_pkg", "echo_args")


def _ros2run(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    return subprocess.run([str(ROS2RUN), *args], env=env, capture_output=True, text=True, timeout=60)


def test_ros2run_execs_with_arguments(prefix: Path, tmp_path: Path):
    proc = _ros2run("fake_pkg", "echo_args", "--ros-args", "-p", "x:=1", "two words")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == [str(prefix / "lib/fake_pkg/echo_args"), "--ros-args", "-p", "x:=1", "two words"]


def test_ros2run_passes_exit_status(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    p = _make_prefix(tmp_path, "rc_pkg", {"fail": "#!/bin/sh\nexit 7\n"})
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(p))
    assert _ros2run("rc_pkg", "fail").returncode == 7


def test_ros2run_errors(prefix: Path):
    proc = _ros2run("fake_pkg", "nope")
    assert proc.returncode == 1 and "echo_args" in proc.stderr
    proc = _ros2run("no_such_pkg", "x")
    assert proc.returncode == 1 and "colcon build" in proc.stderr
    assert _ros2run().returncode == 2
    assert _ros2run("--help").returncode == 0


def test_module_cli_matches(prefix: Path):
    proc = subprocess.run(
        [sys.executable, "-m", "serl_ros.ament", "fake_pkg", "echo_args", "z"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[1:] == ["z"]


def test_ament_module_is_free_of_rclpy():
    code = "import sys, serl_ros.ament; sys.exit('rclpy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, timeout=60).returncode == 0
