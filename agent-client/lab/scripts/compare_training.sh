#!/usr/bin/env bash
# Issue 4's training comparisons: each variant is scenarios/train/default.toml with one or two
# keys changed, trained once per training seed, then evaluated on A-D (30 missions, seed 7).
# Usage, from the repo root:
#   agent-client/lab/scripts/compare_training.sh [JOBS] [SEEDS]
# JOBS parallel trainings (default 2); SEEDS the training seeds, space-separated (default
# "1 2 3"). Writes out/compare/NAME/seed-S/{config.toml,model.xfm,eval.jsonl,...} and prints,
# per variant, the model size, training time and audc_2h per scenario: the mean over training
# seeds and, in brackets, the lowest and highest seed's mean. A variant and seed already
# evaluated is kept, so an interrupted comparison resumes.
set -euo pipefail
cd "$(dirname "$0")/../../.."
jobs="${1:-2}"
seeds="${2:-1 2 3}"
cargo build --release --quiet -p xface-lab --bin xface-train --bin xface-eval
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
  local spec="${1% *}" seed="${1##* }"
  local name="${spec%%|*}" changes="${spec#*|}" dir="out/compare/${spec%%|*}/seed-${1##* }"
  if [[ -s "$dir/eval.jsonl" ]]; then
    echo "kept: $name seed $seed (delete $dir to redo it)"
    return
  fi
  mkdir -p "$dir"
  # Absolute scenario paths, the training seed, then each override replaces its key.
  sed "/^scenarios = /s|\"\([A-Za-z0-9_-]*\).toml\"|\"$root/scenarios/train/\1.toml\"|g; s|^seed = .*|seed = $seed|" \
    scenarios/train/default.toml > "$dir/config.toml"
  IFS=';' read -ra kvs <<< "$changes"
  for kv in "${kvs[@]}"; do
    [[ -z "$kv" ]] && continue
    key="${kv%% =*}"
    sed -i "s|^$key = .*|$kv|" "$dir/config.toml"
  done
  "$B/xface-train" run --config "$dir/config.toml" --out "$dir" > "$dir/train.log" 2>&1
  "$B/xface-eval" --scenario scenarios/eval/A.toml,scenarios/eval/B.toml,scenarios/eval/C.toml,scenarios/eval/D.toml \
    --policy "ddqn:$dir/model.xfm" --runs 30 --seed 7 --json > "$dir/eval.jsonl.tmp"
  mv "$dir/eval.jsonl.tmp" "$dir/eval.jsonl"
  echo "done: $name seed $seed"
}
export -f run_variant
export B root
for v in "${variants[@]}"; do for s in $seeds; do printf '%s %s\n' "$v" "$s"; done; done |
  xargs -d '\n' -P "$jobs" -I{} bash -c 'run_variant "$@"' _ {}
echo
printf '%-34s %8s %8s' variant bytes train_s
for s in A B C D; do printf ' %20s' "audc2h_$s"; done
echo
for v in "${variants[@]}"; do
  name="${v%%|*}"
  python3 - "$name" $seeds <<'PY'
import json, re, statistics, sys
name, seeds = sys.argv[1], sys.argv[2:]
runs = [f"out/compare/{name}/seed-{s}" for s in seeds]
size = statistics.mean(__import__("os").path.getsize(f"{r}/model.xfm") for r in runs)
secs = statistics.mean(int(re.search(r"in (\d+) s", open(f"{r}/train.log").read()).group(1)) for r in runs)
per = [[json.loads(l)["audc_2h"]["mean"] for l in open(f"{r}/eval.jsonl")] for r in runs]
cells = []
for k in range(len(per[0])):
    xs = [p[k] for p in per]
    cells.append(f"{statistics.mean(xs):.3f} [{min(xs):.3f},{max(xs):.3f}]")
print(f"{name:<34} {size:8.0f} {secs:8.0f} " + " ".join(f"{c:>20}" for c in cells))
PY
done
