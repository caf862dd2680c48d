#!/usr/bin/env bash
# The learning-evidence runs of docs/results.md ("Hopper at 300,000 frames"): Hopper-v5, 300,000 frames,
# seeds 0, 1, 2, the paper's defaults (Tables III-IV; learning_starts 10,000, a test every 10,000 frames).
# One part per variant, in the order they were run; resumable (give the same command again after an
# interruption: finished runs are skipped, interrupted ones continue from their checkpoints).
#   benchmarks/results_hopper300k.sh OUT_DIR [td3|serl_os_ef|pderl|erl_os|ablation|all] [JOBS]
# then `python -m serl_ros.suite report OUT_DIR/<part>`, and `benchmarks/collect_results.sh` copies each
# finished run's small files (config.yaml, metrics.csv, suite.json) under docs/results/.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:?usage: $0 OUT_DIR [td3|serl_os_ef|pderl|erl_os|ablation|all] [JOBS]}"; part="${2:-all}"; jobs="${3:-2}"
cd "$repo"
. scripts/setup.sh >/dev/null   # the venv and the build, as ./scripts/run.sh has them
# the paper's clock (learning from 10,000 frames, a test every 10,000), over serl-train's embedded default;
# one torch thread per run whatever JOBS is (two runs share the two cores)
paper=(--set learning_starts=10000 --set test_every=10000 --set test_episodes=5 --set torch_threads=1)
run() { python -m serl_ros.suite run "$out/$1" --envs Hopper-v5 --variants "$1" --seeds 0 1 2 --frames 300000 \
          "${paper[@]}" --jobs "$jobs" --every 300 "${@:2}"; }
for v in td3 serl_os_ef pderl erl_os; do
  if [[ $part == "$v" || $part == all ]]; then run "$v"; fi
done
if [[ $part == ablation || $part == all ]]; then
  # the short ablation of docs/results.md: seed 0 at 60,000 frames, one component changed at a time (the
  # paper's setting is k=0.2), and seed 1 of the paper's setting
  abl=(python -m serl_ros.suite run "$out/ablation" --envs Hopper-v5 --variants serl_os_ef --frames 60000 "${paper[@]}"
       --jobs "$jobs" --every 300)
  "${abl[@]}" --seeds 0 --grid k=0.2,1.0,0.0 --grid experience_filter=off --grid sampling=uniform --grid operators=coin
  "${abl[@]}" --seeds 1 --grid k=0.2
fi
