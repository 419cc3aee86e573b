#!/usr/bin/env bash
# The main job: a whole local X-FACE mission, about three minutes, to watch on the live map.
#
# Builds in release, starts xface-core and eight agents of mixed kinds (4 responders, 2 drones,
# 2 robots) on a 35x35 urban block near Sendai (deploy/mission-field.toml: survivors clustered
# near collapsed buildings, 2 % false alarms the team was not told about) as separate processes
# on loopback with 10 % injected link loss. As on a real mission it runs HTTPS with tokens: a
# throwaway mission is provisioned first (`xface-core init`: a mission CA, the core's
# certificate, one token per agent), the core serves HTTPS with protected reads, and each agent
# trusts only the mission CA (--ca) and writes with its own --token. It prints the live map's
# URL (with a viewer token), then progress from /status, then a summary table and where to
# look. The core stays up until Ctrl-C; every child is stopped on exit.
#
# Environment: PORT (default 8080), LOSS (0.1), TICK_MS (120: 1440 ticks in about three
# minutes), SEED (7), SCENARIO (deploy/mission-field.toml), MODEL (default
# agent-client/models/default.xfm), PRIOR (the core's survivor prior model, default
# agent-client/models/prior.xfm; `none` for the uniform prior), KIT (an existing startup-kit
# directory as `xface-core init --out DIR` writes it; default: a new one in the run dir),
# PHONES (0: kits for this many more responders, beyond the scenario's agents, whose phones
# join through the responder page; their links are printed).
#
# The field variant, on a real area imported from OpenStreetMap (Alofi, Niue, the shipped
# ODbL extract; no [truth]: the simulated world draws its survivors from the map's occupancy):
#   SCENARIO=deploy/field/alofi.toml PHONES=2 ./deploy/mission.sh
# The commander's link (the live map with the commander's token: verdicts on finds) is
# printed either way.
set -euo pipefail
cd "$(dirname "$0")/.."

PORT="${PORT:-8080}"
LOSS="${LOSS:-0.1}"
TICK_MS="${TICK_MS:-120}"
SEED="${SEED:-7}"
SCENARIO="${SCENARIO:-deploy/mission-field.toml}"
MODEL="${MODEL:-agent-client/models/default.xfm}"
PRIOR="${PRIOR:-agent-client/models/prior.xfm}"
URL="https://127.0.0.1:${PORT}"
RUN_DIR="$(mktemp -d "${TMPDIR:-/tmp}/xface-mission.XXXXXX")"
TARGET="${CARGO_TARGET_DIR:-target}"
KIT="${KIT:-}"
PHONES="${PHONES:-0}"

PIDS=()
cleanup() {
  for pid in "${PIDS[@]}"; do kill "$pid" 2>/dev/null || true; done
  wait 2>/dev/null || true
  echo "stopped; logs and data in $RUN_DIR"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

echo "building (release)..."
cargo build --release --quiet -p xface-core --bin xface-core -p xface-agent --bin xface-agent -p xface-lab --bin xface-eval
if [[ ! -f "$MODEL" ]]; then
  echo "no model at $MODEL: training a quick one (a few minutes)..."
  cargo build --release --quiet -p xface-lab --bin xface-train
  "$TARGET/release/xface-train" run --config scenarios/train/quick.toml --out "$RUN_DIR/quick" >/dev/null
  MODEL="$RUN_DIR/quick/model.xfm"
fi

AGENTS="$(python3 -c "import sys, tomllib; print(sum(tomllib.load(open(sys.argv[1], 'rb'))['agents'].values()))" "$SCENARIO")"

# The mission's startup kits: KIT/ca.pem (the mission CA), KIT/core/{core.pem,core.key,tokens},
# KIT/agent-N/{token,ca.pem}.
if [[ -z "$KIT" ]]; then
  KIT="$RUN_DIR/kit"
  "$TARGET/release/xface-core" init --out "$KIT" --agents "$((AGENTS + PHONES))" >"$RUN_DIR/init.log" 2>&1 || {
    cat "$RUN_DIR/init.log"
    echo "cannot provision the mission (xface-core init); see above"
    exit 1
  }
fi
for f in ca.pem core/core.pem core/core.key core/tokens; do
  [[ -f "$KIT/$f" ]] || { echo "$KIT/$f is missing: not a startup kit of xface-core init"; exit 1; }
done
for id in $(seq "$AGENTS"); do
  [[ -f "$KIT/agent-$id/token" ]] || {
    echo "$KIT has no kit for agent $id: $SCENARIO has $AGENTS agents (xface-core init --out $KIT --add-agent $id)"
    exit 1
  }
done
CA="$KIT/ca.pem"
# Any token of the token file opens the protected views; agent 1's serves the viewer here.
VIEW_TOKEN="$(tr -d '[:space:]' <"$KIT/agent-1/token")"
# The script's own reads: trust only the mission CA, and send the viewer token.
get() { curl -sf --cacert "$CA" -H "Authorization: Bearer $VIEW_TOKEN" "$URL$1"; }

"$TARGET/release/xface-core" --bind "127.0.0.1:${PORT}" --data-dir "$RUN_DIR/core" \
  --scenario "$SCENARIO" --seed "$SEED" --model "$MODEL" --prior "$PRIOR" \
  --tls-cert "$KIT/core/core.pem" --tls-key "$KIT/core/core.key" \
  --token-file "$KIT/core/tokens" --protect-reads \
  --round-deadline-s 5 --agent-timeout-s 10 >"$RUN_DIR/core.log" 2>&1 &
PIDS+=("$!")
for _ in $(seq 100); do
  get /health >/dev/null 2>&1 && break
  sleep 0.1
done
get /health >/dev/null || { echo "the core did not start; see $RUN_DIR/core.log"; exit 1; }

AGENT_PIDS=()
for id in $(seq "$AGENTS"); do
  "$TARGET/release/xface-agent" --id "$id" --core "$URL" --scenario "$SCENARIO" --seed "$SEED" \
    --ca "$KIT/agent-$id/ca.pem" --token "$(tr -d '[:space:]' <"$KIT/agent-$id/token")" \
    --loss "$LOSS" --tick-ms "$TICK_MS" --data-dir "$RUN_DIR/agent-$id" --settle-s 6 --json \
    >"$RUN_DIR/agent-$id.json" 2>"$RUN_DIR/agent-$id.log" &
  PIDS+=("$!")
  AGENT_PIDS+=("$!")
done
echo "core on $URL (HTTPS, tokens), $AGENTS agents ($SCENARIO), ${LOSS} loss, ${TICK_MS} ms per 20 s tick"
echo "live map: $URL/?token=$VIEW_TOKEN"
COMMANDER_TOKEN=""
if [[ -f "$KIT/commander/token" ]]; then
  COMMANDER_TOKEN="$(tr -d '[:space:]' <"$KIT/commander/token")"
  echo "commander's live map (verdicts on finds): $URL/?token=$COMMANDER_TOKEN"
fi
for ((phone = AGENTS + 1; phone <= AGENTS + PHONES; phone++)); do
  if [[ -f "$KIT/agent-$phone/token" ]]; then
    echo "responder $phone's phone: $URL/responder?token=$(tr -d '[:space:]' <"$KIT/agent-$phone/token")"
  fi
done
echo "  its certificate is signed by this mission's own CA, $CA, which no browser knows:"
echo "  accept the browser's warning once, or import that file as a trusted authority."
echo "  This script talks to the core with curl --cacert $CA."

cat >"$RUN_DIR/progress.py" <<'EOF'
import json, sys
d = json.loads(sys.stdin.read() or "{}")
if not d:
    print("  (core not answering)")
    sys.exit()
h = d.get("sim_time_s", 0) / 3600
states = [f.get("state") for f in d.get("finds", [])]
print("  t=%4.1f h  coverage %5.1f%%  confirmed %2d  pending %2d  verified %d  rejected %d  rounds %d  model v%s  agents active %d" % (
    h, 100 * d.get("coverage_ratio", 0), d.get("confirmed_survivors", 0), states.count("pending"),
    states.count("verified"), states.count("rejected"), d.get("rounds", 0),
    d.get("model_version"), d.get("agents_active", 0)))
EOF
cat >"$RUN_DIR/summary.py" <<'EOF'
import json, os, sys
d = json.load(sys.stdin)
run = sys.argv[1]
print("%5s %9s %7s %6s %7s %7s %9s %5s" % ("agent", "kind", "reports", "scans", "battery", "link ok", "KiB/h", "model"))
for a in d.get("agents", []):
    try:
        s = json.load(open(os.path.join(run, "agent-%d.json" % a["id"])))
    except Exception:
        s = {}
    link = s.get("link", {})
    ok = link.get("ok", 0) / max(link.get("requests", 1), 1)
    print("%5d %9s %7d %6d %7.2f %6.0f%% %9.1f %5s" % (
        a["id"], a["kind"], a["reports"], s.get("acked_scans", 0), a["battery"], 100 * ok,
        s.get("bytes_per_mission_hour", 0) / 1024, s.get("model_version")))
print()
finds = d.get("finds", [])
pending = [f for f in finds if f.get("state") == "pending"]
states = [f.get("state") for f in finds]
print("coverage %.1f%%, confirmed %d (verified by a person %d, rejected %d), pending finds %d, federation rounds %d, global model v%s, mission time %.1f h" % (
    100 * d["coverage_ratio"], d["confirmed_survivors"], states.count("verified"), states.count("rejected"),
    len(pending), d["rounds"], d["model_version"], d["sim_time_s"] / 3600))
try:
    j = json.load(open(os.path.join(run, "judged.json")))
    print("of the %d confirmed: %d hold a survivor, %d do not (judged by the simulated world, which the core never sees; %d survivors placed)" % (
        j["confirmed"], j["true_confirmations"], j["false_confirmations"], j["survivors"]))
except Exception:
    print("(the simulated world's judgement of the confirmations is missing: see %s/judge.log)" % run)
b = d.get("belief")
if b:
    pd = b["detection_prob"]
    share = b.get("learned_prior_share")  # absent from a core older than the weighing
    print("belief: false alarms %.4f (file %.4f), detection responder %.2f drone %.2f robot %.2f, prior v%d (learned share %s), %d refits" % (
        b["false_alarm_prob"], b["nominal_false_alarm_prob"], pd["responder"], pd["drone"], pd["robot"],
        b["prior_version"], "-" if share is None else "%.2f" % share, b["refits"]))
EOF
status() { get /status 2>/dev/null || echo '{}'; }
progress() { python3 "$RUN_DIR/progress.py"; }
while true; do
  running=0
  for pid in "${AGENT_PIDS[@]}"; do kill -0 "$pid" 2>/dev/null && running=$((running + 1)); done
  [[ $running -eq 0 ]] && break
  status | progress
  sleep 3
done

failed=0
for pid in "${AGENT_PIDS[@]}"; do wait "$pid" || failed=$((failed + 1)); done

echo
echo "mission over ($failed agent(s) failed)"
# Which confirmations are true: only the simulated world knows (xface-eval --judge rebuilds it
# from the scenario and seed, as the agents' sensors do; the core never links it).
get /coverage 2>/dev/null | "$TARGET/release/xface-eval" --judge - --scenario "$SCENARIO" --seed "$SEED" \
  >"$RUN_DIR/judged.json" 2>"$RUN_DIR/judge.log" || true
status | python3 "$RUN_DIR/summary.py" "$RUN_DIR"
echo
echo "live map: $URL/?token=$VIEW_TOKEN  (certificate: the mission CA in $CA)"
[[ -n "$COMMANDER_TOKEN" ]] && echo "commander: $URL/?token=$COMMANDER_TOKEN  (verify or reject each find)"
echo "exports:  $URL/v1/export/geojson  $URL/v1/export/gpx  $URL/v1/export/kml"
echo "ICS:      $URL/v1/export/ics214 (activity log)  $URL/v1/export/ics204 (assignments)"
echo "status:   $URL/status"
echo "coverage: $URL/coverage"
echo "metrics:  $URL/metrics"
echo "  e.g. curl --cacert $CA -H 'Authorization: Bearer $VIEW_TOKEN' $URL/v1/export/geojson"
echo "the core stays up; Ctrl-C to stop"
wait "${PIDS[0]}"
