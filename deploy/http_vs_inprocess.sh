#!/usr/bin/env bash
# Issue 6's target: scenario A flown over HTTP (one xface-core, four xface-agent processes,
# 20 % injected loss) against the same model in-process (xface-eval), mission seeds 1..N.
#   deploy/http_vs_inprocess.sh [N] [MODEL]
# Prints per-seed AUDC over HTTP (from the core's /coverage confirmation times), the mean,
# the in-process mean over the same mission seeds, and each agent's bytes per mission hour.
set -euo pipefail
cd "$(dirname "$0")/.."
N="${1:-10}"
MODEL="${2:-agent-client/models/default.xfm}"
SC=scenarios/eval/A.toml
cargo build --release --quiet -p xface-core -p xface-agent -p xface-lab --bin xface-core --bin xface-agent --bin xface-eval
B=./target/release
sum=0
for s in $(seq 1 "$N"); do
  D=$(mktemp -d)
  P=$((19000 + s))
  "$B/xface-core" --bind "127.0.0.1:$P" --data-dir "$D/core" --scenario "$SC" --seed "$s" \
    --model "$MODEL" --round-deadline-s 2 --rate-per-s 0 >/dev/null 2>&1 &
  C=$!
  for _ in $(seq 50); do curl -sf "127.0.0.1:$P/health" >/dev/null 2>&1 && break; sleep 0.1; done
  pids=()
  for i in 1 2 3 4; do
    "$B/xface-agent" --id "$i" --core "http://127.0.0.1:$P" --scenario "$SC" --seed "$s" \
      --loss 0.2 --tick-ms 5 --settle-s 3 --data-dir "$D/a$i" >/dev/null 2>&1 &
    pids+=($!)
  done
  wait "${pids[@]}"
  a=$(curl -sf "127.0.0.1:$P/coverage" | python3 -c "
import json, sys
d = json.load(sys.stdin); T = 1080; tick = 20.0; n = 15
print(round(sum(max(0, T - int(c['time_s'] // tick)) / T for c in d['confirmations']) / n, 4))")
  bytes=$(for i in 1 2 3 4; do python3 -c "import json; print(int(json.load(open('$D/a$i/summary.json'))['bytes_per_mission_hour']))"; done | tr '\n' ' ')
  echo "seed $s  http audc $a  bytes/agent/mission-hour: $bytes"
  sum=$(python3 -c "print($sum + $a)")
  kill "$C" 2>/dev/null || true
  wait "$C" 2>/dev/null || true
  rm -rf "$D"
done
echo "http mean audc over $N seeds: $(python3 -c "print(round($sum / $N, 4))")"
"$B/xface-eval" --scenario "$SC" --policy "ddqn:$MODEL" --runs "$N" --seed 1 --consecutive-seeds
