#!/usr/bin/env bash
# The main job: a whole local X-FACE run on scenario A.
#
# Until the core daemon and the agent runtime land (issues 5 and 6), this runs the three
# baseline searchers on scenario A in the simulated world, 30 seeded missions each, and
# prints the comparison table. Extra arguments go to xface-eval (e.g. --runs 100 --json).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet -p xface-agent --bin xface-eval
exec ./target/release/xface-eval \
  --scenario scenarios/eval/A.toml \
  --policy random-walk,sweep,greedy \
  --runs 30 --seed 7 "$@"
