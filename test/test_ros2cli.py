"""The real `ros2` command line against a live run: every `ros2 ...` line of README.md, run as a user would
type it (the README's `/serl` namespace and config path swapped for this test's), with what each prints
checked.

The Jazzy `ros2cli` packages are not on PyPI; `../shared/tools/ros2cli/wheels` holds wheels built unchanged
from their sources. When that folder exists (or SERL_ROS2CLI_WHEELS names another), they are installed into
this venv (no index: their one runtime dependency not in it, psutil, is pinned in requirements.txt); when it
does not, the test is skipped, saying so. The commands go through the ros2 daemon, as a user's do; the daemon
of this session's ROS domain is stopped at the end.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nodesys import leftover_processes, params_text, stop_process_group

REPO = Path(__file__).resolve().parents[1]
WHEELS = Path(os.environ.get("SERL_ROS2CLI_WHEELS", REPO.parent / "shared" / "tools" / "ros2cli" / "wheels"))
PACKAGES = ["ros2cli", "ros2topic", "ros2node", "ros2service", "ros2param", "ros2run", "ros2pkg", "ros2interface",
            "rosidl_runtime_py"]
ROS2 = Path(sys.executable).parent / "ros2"


def readme_ros2_lines() -> list[str]:
    """Every line of a ```bash block of README.md that is a `ros2 ...` command (its comment removed)."""
    out, in_block = [], False
    for line in (REPO / "README.md").read_text().splitlines():
        if line.startswith("```"):
            in_block = line.strip() == "```bash"
            continue
        if in_block and line.startswith("ros2 "):
            out.append(re.sub(r"\s+#.*$", "", line).strip())
    return out


def _ensure_cli() -> None:
    if importlib.util.find_spec("ros2cli") is not None and ROS2.exists():
        return
    if not WHEELS.is_dir():
        pytest.skip(f"no ros2cli wheels at {WHEELS} (set SERL_ROS2CLI_WHEELS to their folder): the real ros2 "
                    "CLI is not on PyPI, so the README's ros2 lines cannot run here")
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-index", "--find-links", str(WHEELS),
                           *PACKAGES], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, f"installing the ros2cli wheels from {WHEELS} failed:\n{proc.stderr[-3000:]}"
    assert ROS2.exists(), f"{ROS2} is missing after installing the ros2cli wheels"


def _env() -> dict[str, str]:
    return {**os.environ, "PATH": f"{ROS2.parent}{os.pathsep}{os.environ.get('PATH', '')}", "PYTHONUNBUFFERED": "1"}


def _in_setup(argv: list[str]) -> list[str]:
    """argv in the environment scripts/setup.sh prepares (the colcon install on the ament index)."""
    return ["bash", "-c", f'SERL_ROS_QUIET=1 . "{REPO}/scripts/setup.sh" && exec "$@"', "ros2", *argv]


def run_cli(line: str, until: str, tmp: Path, timeout: float = 20.0, tries: int = 5) -> str:
    """Run the command `line`; done when its output (stdout and stderr) matches the regex `until` (a command
    that does not end by itself, `topic echo` or `hz`, is then interrupted as with Ctrl-C). A first call may
    come before the daemon has discovered the run (ros2cli's README: give it time or retry), so a command
    whose output does not match is run again, up to `tries` times; the last output goes into the failure."""
    out_path = tmp / "cli.out"
    text = ""
    for _ in range(tries):
        with open(out_path, "w") as out:
            proc = subprocess.Popen(_in_setup(shlex.split(line)), stdout=out, stderr=subprocess.STDOUT, env=_env(),
                                    start_new_session=True)  # fmt: skip
        deadline = time.monotonic() + timeout
        while True:
            text = out_path.read_text(errors="replace")
            if re.search(until, text, re.S):
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGINT)
                try:
                    proc.wait(timeout=10)
                finally:
                    stop_process_group(proc)
                return text
            if proc.poll() is not None or time.monotonic() > deadline:
                stop_process_group(proc)
                break
            time.sleep(0.1)
        time.sleep(1.0)
    pytest.fail(f"`{line}` never printed /{until}/ in {tries} tries; its last output:\n{text[-3000:]}")


def test_every_readme_ros2_line_against_a_live_run(tmp_path):
    _ensure_cli()
    lines = readme_ros2_lines()
    ns = f"/cli_{os.getpid()}"
    params = tmp_path / "params.yaml"
    params.write_text(params_text(total_frames=1_000_000))
    run = tmp_path / "run"
    mine = lambda line: line.replace("/serl/", f"{ns}/").replace("src/serl_ros/config/hopper.yaml", str(params))  # noqa: E731
    # what each README line must print (a regex over its output), in the order they run: the run first,
    # then the look-around lines, the parameters, and the services, `stop` last
    expect = {
        "ros2 node list": rf"{ns}/coordinator\n.*{ns}/learner",
        "ros2 node info /serl/learner": rf"{ns}/learner\n  Subscribers:.*{ns}/rollouts: std_msgs/msg/Float32MultiArray"
                                        rf".*Publishers:.*{ns}/rl_actor.*Service Servers:.*{ns}/learner/describe_parameters",
        "ros2 topic list -t": rf"{ns}/rl_actor \[std_msgs/msg/Float32MultiArray\].*{ns}/status \[std_msgs/msg/String\]",
        "ros2 topic echo --once --full-length /serl/status": r"data: '\{\"schema\": \"status\", \"v\": 1, \"state\": "
                                                              r"\"running\".*\"learner\": \"ok\".*\"mac\":\"[0-9a-f]{32}\"\}'",
        "ros2 topic echo --full-length /serl/metrics": r"data: '\{\"schema\": \"metrics\".*\"row\": \{\"generation\": \d+"
                                                       r".*\"fitness_individuals\": \"[-0-9.;]+\".*\"mac\":\"[0-9a-f]{32}\"\}'",
        "ros2 topic echo --no-arr /serl/rl_actor": r"dim: '<sequence type: std_msgs/msg/MultiArrayDimension, length: \d+>'"
                                                   r".*data: '<sequence type: float, length: \d+>'",
        "ros2 topic echo /diagnostics": rf"name: 'serl_ros: {ns}/\w+'.*hardware_id: .*key: role",
        "ros2 topic hz /diagnostics": r"average rate: \d+\.\d+",
        "ros2 param describe /serl/learner beta": r"Parameter name: beta\n  Type: double\n.*Read only: true\n"
                                                  r"    Min value: 0\.0\n    Max value: 1\.0\n"
                                                  r"    Additional constraints: 0 < beta < 1",
        "ros2 param get /serl/learner beta": r"Double value is: 0\.25",
        "ros2 param set /serl/learner beta 0.5": r"Setting parameter failed: Trying to set a read-only parameter: beta",
        "ros2 param set /serl/coordinator stall_timeout 120.0": r"Set parameter successful",
        "ros2 service call /serl/pause std_srvs/srv/Trigger": r"success=True, message='pausing after generation \d+'",
        "ros2 service call /serl/checkpoint std_srvs/srv/Trigger": r"success=True, message='checkpoint now, at generation \d+'",
        "ros2 service call /serl/resume std_srvs/srv/Trigger": r"success=True, message='running'",
        "ros2 service call /serl/stop std_srvs/srv/Trigger": r"success=True, message='stopping after generation \d+ with a checkpoint'",
    }
    start = "ros2 run serl_ros coordinator --ros-args --params-file src/serl_ros/config/hopper.yaml"
    assert start in lines, "README.md no longer shows how to start a run with ros2 run"
    unchecked = [ln for ln in lines if ln != start and ln not in expect]
    assert not unchecked, f"README.md shows ros2 lines this test does not check: {unchecked}"
    missing = [ln for ln in expect if ln not in lines]
    assert not missing, f"this test checks ros2 lines README.md no longer shows: {missing}"

    with open(tmp_path / "coordinator.out", "w") as out:
        proc = subprocess.Popen(_in_setup([*shlex.split(mine(start)), "-p", f"namespace:={ns}", "-p", f"run_dir:={run}",
                                           "-p", "workers:=2"]),
                                stdout=out, stderr=subprocess.STDOUT, env=_env(), start_new_session=True)  # fmt: skip
    said = {}
    try:
        deadline = time.monotonic() + 120
        while not (run / "metrics.csv").exists():  # the run is past its first generation
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "coordinator.out").read_text()[-3000:]
            time.sleep(0.2)
        for line in expect:
            said[line] = run_cli(mine(line), expect[line], tmp_path)
        proc.wait(timeout=120)
    finally:
        stop_process_group(proc)
        subprocess.run(_in_setup(["ros2", "daemon", "stop"]), env=_env(), capture_output=True, timeout=60)
    out = (tmp_path / "coordinator.out").read_text(errors="replace")
    assert proc.returncode == 0, out[-3000:]
    assert "parameter 'stall_timeout' = 120.0 from now on" in out
    assert (run / "checkpoint.pt").exists()
    assert not leftover_processes(ns)
