#!/usr/bin/env bash
# Paper 001 end to end on simulated data: the two-stage segmentation scored by cue on a test
# dataset with the paper's chosen setting (λ_sub = 1e-8, ρ = 12; γ in newtons), then λ_sub
# tuned by timing error on a training dataset and checked on the test one, with HTML reports.
# The paper's full grid (5 λ_sub × 4 ρ × 8 γ, graphs/bimanual/grid.toml) is 160 settings: pass
# it as GRID to run all of it (about 16 minutes on two cores in a release build).
#   examples/reproduce/paper_001.sh [OUT_DIR] [TEST_TRIALS] [TRAIN_TRIALS] [GRID]
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${1:-out/paper_001}
test_trials=${2:-20}
train_trials=${3:-10}
grid=${4:-}
segflow=${SEGFLOW:-target/release/segflow}
[ -x "$segflow" ] || cargo build --release --bin segflow
mkdir -p "$out/reports"
"$segflow" simulate bimanual_bottle --trials "$test_trials" --seed 100 --out "$out/test" --overwrite
"$segflow" simulate bimanual_bottle --trials "$train_trials" --seed 200 --out "$out/train" --overwrite
echo "== the two-stage segmentation on the test trials"
"$segflow" eval graphs/bimanual/two_stage.toml --dataset "$out/test" \
  --report "$out/reports/two_stage.html" | tee "$out/eval.txt"
if [ -z "$grid" ]; then
  grid="$out/lambda_sub.toml"
  printf '[sub]\nsegment_s = [5.0, 50.0, 500.0, 5e3, 5e4]\n' > "$grid"
fi
echo "== tuning on the training trials, by timing error"
"$segflow" tune graphs/bimanual/two_stage.toml --dataset "$out/train" --test-dataset "$out/test" \
  --grid "$grid" --metric timing_error --out "$out/tuned.toml" --report "$out/reports/tune.html" \
  | tee "$out/tune.txt"
