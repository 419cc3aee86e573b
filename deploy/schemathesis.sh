#!/usr/bin/env bash
# Fuzzes a live xface-core against its own /openapi.json with schemathesis (every phase, every
# check), twice: an open core (no token file), then one with --token-file and --protect-reads
# (requests carry agent 1's bearer token). Each run gets a fresh core on a free loopback port
# with a temp data dir; the core is stopped and the dir removed afterwards.
#   deploy/schemathesis.sh
# Prints one summary line per run and exits non-zero if either run found a failure.
# Environment: SCHEMATHESIS (the CLI, default `schemathesis`), XFACE_ST_EXAMPLES (test cases
# per operation and phase, default 100), XFACE_ST_SEED (default 1: reproducible runs; set it
# to `random` for a new seed), XFACE_ST_OUT (a dir to keep each run's output and core log in),
# CARGO_FLAGS (default --locked), CARGO_TARGET_DIR.
set -euo pipefail
cd "$(dirname "$0")/.."
ST="${SCHEMATHESIS:-schemathesis}"
EXAMPLES="${XFACE_ST_EXAMPLES:-100}"
SEED="${XFACE_ST_SEED:-1}"
read -r -a CARGO_ARGS <<<"${CARGO_FLAGS:---locked}"
command -v "$ST" >/dev/null 2>&1 || {
  echo "schemathesis not found: pip install schemathesis==4.32.5 (or set SCHEMATHESIS)" >&2
  exit 2
}
cargo build --quiet "${CARGO_ARGS[@]}" -p xface-core --bin xface-core
CORE="${CARGO_TARGET_DIR:-target}/debug/xface-core"
SCENARIO=scenarios/eval/A.toml
# A global model, so GET /v1/model answers 200 with its version header, not only 404.
MODEL=agent-client/models/default.xfm

WORK=$(mktemp -d)
CORE_PID=""
stop_core() {
  if [[ -n "$CORE_PID" ]]; then
    kill "$CORE_PID" 2>/dev/null || true
    wait "$CORE_PID" 2>/dev/null || true
    CORE_PID=""
  fi
}
trap 'stop_core; rm -rf "$WORK"' EXIT

free_port() {
  python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# run NAME [core flags...] -- [schemathesis flags...]
run() {
  local name=$1
  shift
  local core_flags=() st_flags=()
  while [[ $# -gt 0 && $1 != "--" ]]; do core_flags+=("$1"); shift; done
  [[ $# -gt 0 ]] && shift
  st_flags=("$@")
  local port dir log out
  port=$(free_port)
  dir="$WORK/$name"
  log="$WORK/$name-core.log"
  out="$WORK/$name-schemathesis.txt"
  mkdir -p "$dir"
  # --rate-per-s 0: the fuzzer's own pace must not turn its tests into 429s.
  "$CORE" --bind "127.0.0.1:$port" --data-dir "$dir/data" --scenario "$SCENARIO" \
    --model "$MODEL" --rate-per-s 0 "${core_flags[@]}" >"$log" 2>&1 &
  CORE_PID=$!
  local up=""
  for _ in $(seq 100); do
    if curl -sf "http://127.0.0.1:$port/health" >/dev/null 2>&1; then up=1; break; fi
    sleep 0.1
  done
  if [[ -z "$up" ]]; then
    echo "schemathesis $name: the core did not start:" >&2
    cat "$log" >&2
    return 1
  fi
  local seed_flag=()
  [[ "$SEED" != "random" ]] && seed_flag=(--seed "$SEED")
  local rc=0 config
  config=$(realpath "${CONFIG:-deploy/schemathesis.toml}")
  # Run from the temp dir: schemathesis keeps a crash cache (.schemathesis/) where it runs.
  (cd "$WORK" && "$ST" --config-file "$config" run "http://127.0.0.1:$port/openapi.json" \
    --checks all --max-examples "$EXAMPLES" "${seed_flag[@]}" --no-color \
    --generation-database none \
    "${st_flags[@]}") >"$out" 2>&1 || rc=$?
  stop_core
  # From the closing summary: "Tested: N" operations, the "N generated, ..." test cases line
  # and the last "=== ... in Ns ===" line.
  local ops cases verdict failures
  ops=$(sed -n 's/^ *Tested: *\([0-9]*\).*/\1/p' "$out" | tail -1)
  cases=$(grep -E '^ *[0-9]+ generated' "$out" | tail -1 | sed -E 's/^ *//')
  verdict=$(grep -E '^=+ .* in [0-9.]+s =+$' "$out" | tail -1 | sed -E 's/^=+ (.*) =+$/\1/')
  failures=$(sed -n -E 's/.*found ([0-9]+) unique failures?.*/\1/p' "$out" | tail -1)
  echo "schemathesis $name: ${ops:-?} operations; ${cases:-no test cases}; ${failures:-0} failures; ${verdict:-no summary}; exit $rc"
  if [[ -n "${XFACE_ST_OUT:-}" ]]; then
    mkdir -p "$XFACE_ST_OUT"
    cp "$out" "$log" "$XFACE_ST_OUT/"
  fi
  if [[ $rc -ne 0 ]]; then
    tail -n 80 "$out" >&2
    echo "(set XFACE_ST_OUT=DIR to keep the whole output and the core's log)" >&2
  fi
  return "$rc"
}

status=0
run open || status=1

# Agent 1's token; the path id is agent 1 in most tests so the writes get past 403 and reach
# the state (other ids still come, and must be refused with 403).
TOKEN="st-$(python3 -c 'import secrets; print(secrets.token_hex(16))')"
# The token file holds its hash only, as `xface-core init` writes it.
printf '1 sha256:%s\n' "$(printf %s "$TOKEN" | sha256sum | cut -d' ' -f1)" >"$WORK/tokens.txt"
CONFIG="$WORK/token.toml"
cat deploy/schemathesis.toml - >"$CONFIG" <<'EOF'

[dictionaries.agent]
values = [1]

[parameters]
"path.id" = { dictionary = "agent", probability = 0.8 }
EOF
CONFIG="$CONFIG" run token --token-file "$WORK/tokens.txt" --protect-reads -- \
  -H "Authorization: Bearer $TOKEN" || status=1
exit "$status"
