#!/usr/bin/env bash
# Runs the Rust learner bench and its PyTorch counterpart back to back, same machine, same
# conditions. Both report wall time and on-CPU thread time (the latter is the fair figure on
# a shared machine). Usage, from the repo root:
#   agent-client/scripts/learner_vs_torch.sh [seconds-per-measurement] [input-width]
# Set CARGO_TARGET_DIR as usual; needs python3 with torch.
set -euo pipefail
secs="${1:-5}"
# Input width: 355 is the shipped default model (7x7 window), 605 the issue's reference net.
input="${2:-355}"
here="$(cd "$(dirname "$0")" && pwd)"
echo "== Rust (criterion wall times, then wall vs on-CPU per call) =="
XFACE_BENCH_INPUT="$input" XFACE_BENCH_SECS="$secs" cargo bench -p xface-agent --bench learner -- --warm-up-time 1 --measurement-time "$secs" \
  'update_b128|forward_one|act_greedy' 2>&1 | grep -E ' time:|us/call|^-- '
echo "== PyTorch (CPU, 1 thread) =="
python3 "$here/torch_learner_bench.py" --seconds "$secs" --input "$input"
