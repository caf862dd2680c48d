#!/usr/bin/env bash
# The main job: prepare the environment (scripts/setup.sh: venv, pip, colcon build) and start serl-train.
# Arguments go to serl-train; with no --config it runs its embedded default configuration.
#
# On a real ROS 2 Jazzy install, after `colcon build` and `source install/setup.bash` in a workspace, the
# equivalent is:  ros2 run serl_ros serl-train [ARGS...]
# scripts/ros2run does the same lookup as `ros2 run` here, where the ros2 CLI is absent.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=setup.sh
. "$repo/scripts/setup.sh"
exec "$repo/scripts/ros2run" serl_ros serl-train "$@"
