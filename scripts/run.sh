#!/usr/bin/env bash
# The main job: prepare the environment (scripts/setup.sh: venv, pip, colcon build) and start the
# coordinator, which spawns the other nodes (evolution, learner, experience_filter, one rollout worker) and
# runs the embedded default configuration (config/default.yaml). Arguments go to the coordinator, e.g.
#   ./scripts/run.sh --ros-args --params-file config/hopper.yaml -p workers:=2 -p sync_mode:=async
#
# On a real ROS 2 Jazzy install, after `colcon build` and `source install/setup.bash` in a workspace, the
# equivalent is:  ros2 run serl_ros coordinator [ARGS...]
# scripts/ros2run does the same lookup as `ros2 run` here, where the ros2 CLI is absent.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=setup.sh
. "$repo/scripts/setup.sh"
exec "$repo/scripts/ros2run" serl_ros coordinator "$@"
