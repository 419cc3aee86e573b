#!/usr/bin/env bash
# Issue 4's training comparisons: each variant is scenarios/train/default.toml with one or two
# keys changed, trained, then evaluated on A-D (30 seeds, seed 7). Usage, from the repo root:
#   agent-client/scripts/compare_training.sh [JOBS]      (JOBS parallel trainings, default 2)
# Writes out/compare/NAME/{config.toml,model.xfm,eval.jsonl,...} and prints a summary table.
set -euo pipefail
cd "$(dirname "$0")/../.."
jobs="${1:-2}"
cargo build --release --quiet -p xface-agent --bin xface-train --bin xface-eval
B=./target/release
root="$(pwd)"
variants=(
  "federated-reliability-loss10-aasq|"
  "centralised|mode = \"centralised\""
  "isolated|mode = \"isolated\""
  "reliability-loss0|link_loss = 0.0"
  "reliability-loss20|link_loss = 0.2"
  "reliability-loss50|link_loss = 0.5"
  "fedavg-loss0|aggregation = \"fedavg\";link_loss = 0.0"
  "fedavg-loss20|aggregation = \"fedavg\";link_loss = 0.2"
  "fedavg-loss50|aggregation = \"fedavg\";link_loss = 0.5"
  "uniform8|scheme = \"uniform8\""
  "f32|scheme = \"f32\""
)
run_variant() {
  set -euo pipefail
  local name="${1%%|*}" changes="${1#*|}" dir="out/compare/${1%%|*}"
  mkdir -p "$dir"
  # Absolute scenario paths, then each override replaces its key.
  sed "s|\"grid\([0-9]*\).toml\"|\"$root/scenarios/train/grid\1.toml\"|g" scenarios/train/default.toml > "$dir/config.toml"
  IFS=';' read -ra kvs <<< "$changes"
  for kv in "${kvs[@]}"; do
    [[ -z "$kv" ]] && continue
    key="${kv%% =*}"
    sed -i "s|^$key = .*|$kv|" "$dir/config.toml"
  done
  "$B/xface-train" run --config "$dir/config.toml" --out "$dir" > "$dir/train.log" 2>&1
  "$B/xface-eval" --scenario scenarios/eval/A.toml,scenarios/eval/B.toml,scenarios/eval/C.toml,scenarios/eval/D.toml \
    --policy "ddqn:$dir/model.xfm" --runs 30 --seed 7 --json > "$dir/eval.jsonl"
  echo "done: $name"
}
export -f run_variant
export B root
printf '%s\n' "${variants[@]}" | xargs -d '\n' -P "$jobs" -I{} bash -c 'run_variant "$@"' _ {}
echo
printf '%-36s %8s %10s' variant bytes train_s
for s in A B C D; do printf ' %9s' "audc2h_$s"; done
echo
for v in "${variants[@]}"; do
  name="${v%%|*}"; dir="out/compare/$name"
  bytes=$(stat -c %s "$dir/model.xfm")
  secs=$(grep -o 'in [0-9]* s' "$dir/train.log" | grep -o '[0-9]*')
  printf '%-36s %8s %10s' "$name" "$bytes" "$secs"
  python3 -c "
import json,sys
for line in open('$dir/eval.jsonl'):
    r=json.loads(line); print(' %5.3f±%.3f' % (r['audc_2h']['mean'], r['audc_2h']['ci95']), end='')
print()"
done
