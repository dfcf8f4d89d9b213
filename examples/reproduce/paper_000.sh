#!/usr/bin/env bash
# Paper 000 end to end on simulated data: a training and a test dataset per task, the
# baselines' hyperparameters tuned by grid search on the training data (as the paper tuned
# them on separate data), then all eight Table I methods scored on the test data, with an
# HTML report per task and per tuning. BENCHMARKS.md records what this printed.
#   examples/reproduce/paper_000.sh [OUT_DIR] [TEST_TRIALS] [TRAIN_TRIALS]
# Runs from the workspace root; SEGFLOW names the binary (default: the release build).
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${1:-out/paper_000}
test_trials=${2:-20}
train_trials=${3:-10}
segflow=${SEGFLOW:-target/release/segflow}
[ -x "$segflow" ] || cargo build --release --bin segflow
mkdir -p "$out/reports"
for task in peg_in_hole bottle_lid; do
  "$segflow" simulate "$task" --trials "$test_trials" --seed 100 --out "$out/$task/test" --overwrite
  "$segflow" simulate "$task" --trials "$train_trials" --seed 200 --out "$out/$task/train" --overwrite
  for method in zvc_pos zvc_ft bocpd_pos bocpd_ft bocpd_vel bocpd_pos_ft bocpd_all; do
    grid=graphs/sugawara/grids/bocpd.toml
    [[ $method == zvc* ]] && grid=graphs/sugawara/grids/zvc.toml
    echo "== tuning $method on $task"
    "$segflow" tune "graphs/sugawara/$method.toml" --dataset "$out/$task/train" \
      --test-dataset "$out/$task/test" --grid "$grid" --top 5 \
      --out "$out/$task/tuned/$method.toml" --report "$out/reports/tune_${task}_$method.html"
  done
  echo "== all methods on the $task test trials"
  "$segflow" eval graphs/sugawara/*.toml --dataset "$out/$task/test" --tuned "$out/$task/tuned" \
    --report "$out/reports/$task.html" | tee "$out/$task/eval.txt"
done
