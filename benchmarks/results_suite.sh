#!/usr/bin/env bash
# The runs behind docs/results.md, as run on this machine (2 cores, runs two at a time, one torch thread
# each). Resumable: give the same command again after an interruption. Usage:
#   benchmarks/results_suite.sh OUT_DIR [main|ablation|antmaze|timing|timing-fair|memg|all]
# then `serl-suite report OUT_DIR/<part>` for the tables and plots.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:?usage: $0 OUT_DIR [main|ablation|antmaze|timing|timing-fair|memg|all]}"; part="${2:-all}"
suite=(python -m serl_ros.suite run)
short=(--set learning_starts=2000 --set test_every=2000)
cd "$repo"
if [[ $part == main || $part == all ]]; then
  "${suite[@]}" "$out/main" --envs Hopper-v5 HalfCheetah-v5 --variants td3 erl_os serl_os_ef --seeds 0 1 2 \
    --frames 20000 "${short[@]}" --jobs 2 --every 60
  # HalfCheetah's population generations are 17,000-27,000 frames: continue those runs to 60,000
  "${suite[@]}" "$out/main" --envs HalfCheetah-v5 --variants td3 erl_os serl_os_ef --seeds 0 1 2 \
    --frames 60000 "${short[@]}" --jobs 2 --every 60
fi
if [[ $part == ablation || $part == all ]]; then
  # the paper's ablations (Tables VI, VII): k = 0.1, 0.3 and beta = 0.5, 0.75, each with the other at its
  # default (k = 0.2, beta = 0.25: those runs are main's serl_os_ef on Hopper-v5)
  "${suite[@]}" "$out/ablation" --envs Hopper-v5 --variants serl_os_ef --grid k=0.1,0.3 --grid beta=0.5,0.75 \
    --seeds 0 1 2 --frames 20000 "${short[@]}" --jobs 2 --every 60
  # the rows at the defaults, and ERL-OS, for the ablation tables: main's Hopper runs (their text files)
  for v in serl_os_ef erl_os; do
    for d in "$out"/main/runs/Hopper-v5/$v/seed*/; do
      [[ -f $d/suite.json ]] || continue
      dst="$out/ablation/runs/Hopper-v5/$v/$(basename "$d")"; mkdir -p "$dst"
      cp "$d"/suite.json "$d"/config.yaml "$d"/metrics.csv "$dst"/
    done
  done
fi
if [[ $part == antmaze || $part == all ]]; then
  "${suite[@]}" "$out/antmaze" --envs AntMaze_UMaze-v5 --variants td3 serl_os_ef --seeds 0 1 \
    --frames 10000 --set learning_starts=2000 --set test_every=2500 --jobs 2 --every 60
fi
if [[ $part == timing || $part == all ]]; then
  # Table IX analogue: every variant on the four MuJoCo environments and one Ant-Maze (the other two mazes
  # are the same robot), a 4,000-frame budget learning from 1,000 (a generation of a population variant on
  # HalfCheetah or Ant is 10,000+ frames, so those runs do one generation and overshoot the budget)
  "${suite[@]}" "$out/timing" --envs Hopper-v5 HalfCheetah-v5 Walker2d-v5 Ant-v5 AntMaze_UMaze-v5 \
    --variants td3 operl gerl erl_os serl_os_ef --seeds 0 --frames 4000 \
    --set learning_starts=1000 --set test_every=4000 --set test_episodes=1 --jobs 2 --every 120
fi
if [[ $part == timing-fair ]]; then
  # issue 13's goal 4 at a budget where TD3 and SERL-OS-EF make the same updates per frame (one per frame from
  # 1,000 on): 100,000 frames, so a HalfCheetah or Ant generation (10,000-27,000 frames) is a few percent of a
  # run; one test at the end. 77 minutes here (not part of `all`)
  "${suite[@]}" "$out/timing-fair" --envs Hopper-v5 HalfCheetah-v5 Walker2d-v5 Ant-v5 AntMaze_UMaze-v5 \
    --variants td3 serl_os_ef --seeds 0 --frames 100000 \
    --set learning_starts=1000 --set test_every=100000 --set test_episodes=1 --jobs 2 --every 300
  # the floor GO's arithmetic puts under goal 4 (measures this machine's GEMM peak: the runs are over by now)
  python benchmarks/timing_floor.py "$out/timing-fair" | tee "$out/timing-fair/floor.md"
fi
if [[ $part == memg || $part == all ]]; then
  # Table XI: the microgrid at 24,000 frames (1,000 training days), profile from $SERL_ROS_MEMG_CSV
  export SERL_ROS_MEMG_CSV="${SERL_ROS_MEMG_CSV:-$repo/../shared/data/memg/concate_year.csv}"
  "${suite[@]}" "$out/memg" --config config/memg.yaml --envs serl_ros/MEMG-v0 --variants td3 serl_os_ef \
    --seeds 0 1 2 --frames 24000 --jobs 2 --every 120
fi
