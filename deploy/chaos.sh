#!/usr/bin/env bash
# Chaos run (issue 12, "an API that survives anything"): scenario D with 8 agents and 30 %
# injected link loss while the core is SIGKILLed and restarted, agents are SIGKILLed and
# restarted, and the journal's disk fails for a while. At the end every acknowledged scan must
# be in the map exactly once and every agent must have finished.
#
# Builds in release, provisions a throwaway mission (`xface-core init`: CA, core certificate,
# one token per agent) and runs as a mission runs: HTTPS, tokens, protected reads. A seeded
# fault schedule (printed first) then plays out during the mission:
#   - CORE_KILLS (5) SIGKILLs of the core at random moments, each followed after a random
#     pause by a restart on the same data dir and port (the restart replays the journal,
#     cutting a torn tail, and refuses to start rather than cut an intact frame: a restart
#     that does not come up fails the run);
#   - AGENT_KILLS (2) SIGKILLs of random agents, each restarted with the same flags and
#     --data-dir (it resumes from its persistent report queue);
#   - one disk-fault window of DISK_FAULT_S (4) seconds: the core runs with SIGXFSZ ignored
#     (`sh -c "trap '' XFSZ; exec ..."`), so `prlimit --fsize` at the newest journal segment's
#     size makes every journal write fail with EFBIG, as a full disk would. During the window
#     /health is sampled every 0.1 s (503s counted, and the writes the core refused with 503
#     are counted from its log); after the limit is lifted the time until /health answers 200
#     again is the recovery time (the core recovers in process).
# Then it waits for every agent to exit, checks exactly-once (each agent's acknowledged
# seq/reports/scans against the core's /status row, the core's applied scans against the
# map's per-cell scan counts), compares confirmed survivors with the in-process evaluation of
# the same model on D (xface-eval, INPROCESS_RUNS missions from seed 7; 0 skips it) and
# prints per-fault figures and, as its last line, one JSON object. Exits non-zero if a scan
# is lost or duplicated, a report is left queued, the core does not restart or an agent fails.
#
# Environment: TICK_MS (30: D's 4320 ticks in about 2-3 minutes), LOSS (0.3), CHAOS_SEED (7,
# the fault schedule), SEED (7, the mission), CORE_KILLS (5), AGENT_KILLS (2), DISK_FAULT_S
# (4), PORT (a free one), MODEL (agent-client/models/default.xfm), INPROCESS_RUNS (30).
set -euo pipefail
cd "$(dirname "$0")/.."

SCENARIO="scenarios/eval/D.toml"
LOSS="${LOSS:-0.3}"
TICK_MS="${TICK_MS:-30}"
CHAOS_SEED="${CHAOS_SEED:-7}"
SEED="${SEED:-7}"
CORE_KILLS="${CORE_KILLS:-5}"
AGENT_KILLS="${AGENT_KILLS:-2}"
DISK_FAULT_S="${DISK_FAULT_S:-4}"
MODEL="${MODEL:-agent-client/models/default.xfm}"
PRIOR="agent-client/models/prior.xfm"
INPROCESS_RUNS="${INPROCESS_RUNS:-30}"
PORT="${PORT:-$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}"
URL="https://127.0.0.1:${PORT}"
TARGET="${CARGO_TARGET_DIR:-target}"
BIN="$TARGET/release"
RUN_DIR="$(mktemp -d "${TMPDIR:-/tmp}/xface-chaos.XXXXXX")"
DATA="$RUN_DIR/core"

command -v prlimit >/dev/null || { echo "prlimit (util-linux) is required for the disk fault"; exit 1; }
command -v curl >/dev/null || { echo "curl is required"; exit 1; }

CORE_PID=""
declare -A AGENT_PID=()
cleanup() {
  # Only the processes this script started and still runs: the current core and agents.
  for pid in "$CORE_PID" "${AGENT_PID[@]}"; do
    [[ -n "$pid" ]] && kill -9 "$pid" 2>/dev/null || true
  done
  wait 2>/dev/null || true
  echo "logs and data in $RUN_DIR" >&2
}
trap cleanup EXIT
trap 'exit 130' INT TERM

now() { date +%s.%N; }
since() { python3 -c "import sys; print('%.2f' % (float(sys.argv[2]) - float(sys.argv[1])))" "$1" "$(now)"; }
fail() {
  echo "CHAOS FAILED: $*"
  python3 -c 'import json, sys; print(json.dumps({"ok": False, "error": sys.argv[1]}))' "$*"
  exit 1
}

echo "building (release)..."
cargo build --release --quiet -p xface-core --bin xface-core -p xface-agent --bin xface-agent -p xface-lab --bin xface-eval
[[ -f "$MODEL" ]] || fail "no model at $MODEL"

AGENTS="$(python3 -c "import sys, tomllib; print(sum(tomllib.load(open(sys.argv[1], 'rb'))['agents'].values()))" "$SCENARIO")"
SURVIVORS="$(python3 -c "import sys, tomllib; print(tomllib.load(open(sys.argv[1], 'rb'))['survivors'])" "$SCENARIO")"
TICKS="$(python3 -c "import sys, tomllib; d = tomllib.load(open(sys.argv[1], 'rb')); print(round(d['hours'] * 3600 * d['speed_mps'] / d['cell_m']))" "$SCENARIO")"

KIT="$RUN_DIR/kit"
"$BIN/xface-core" init --out "$KIT" --agents "$AGENTS" >"$RUN_DIR/init.log" 2>&1 || {
  cat "$RUN_DIR/init.log"
  fail "cannot provision the mission (xface-core init)"
}
CA="$KIT/ca.pem"
TOKEN="$(tr -d '[:space:]' <"$KIT/agent-1/token")"
# The script's own reads trust only the mission CA and carry a token (reads are protected).
code() { curl -s -o /dev/null -w '%{http_code}' --max-time 2 --cacert "$CA" -H "Authorization: Bearer $TOKEN" "$URL$1" || true; }
get() { curl -sf --max-time 5 --cacert "$CA" -H "Authorization: Bearer $TOKEN" "$URL$1"; }
metric() { get /metrics | awk -v m="$1" '$1 == m { print $2 }'; }

# The fault schedule: event times spread over 8-80 % of the mission's expected wall time,
# at least a few seconds apart, kinds shuffled; pauses before each restart random too.
python3 - "$CHAOS_SEED" "$TICKS" "$TICK_MS" "$CORE_KILLS" "$AGENT_KILLS" "$AGENTS" "$DISK_FAULT_S" \
  >"$RUN_DIR/schedule" <<'EOF'
import random, sys
seed, ticks, tick_ms, core_kills, agent_kills, agents, disk_s = sys.argv[1:]
rng = random.Random(int(seed))
wall = int(ticks) * int(tick_ms) / 1000
kinds = ["core"] * int(core_kills) + ["agent"] * int(agent_kills) + ["disk"]
rng.shuffle(kinds)
lo, hi = 0.08 * wall, 0.80 * wall
gap = min(6.0 + float(disk_s), (hi - lo) / (2 * len(kinds)))
while True:
    times = sorted(rng.uniform(lo, hi) for _ in kinds)
    if all(b - a >= gap for a, b in zip(times, times[1:])):
        break
victims = rng.sample(range(1, int(agents) + 1), int(agent_kills))
for t, kind in zip(times, kinds):
    if kind == "core":
        print("%.1f core 0 %.1f" % (t, rng.uniform(0.5, 3.0)))
    elif kind == "agent":
        print("%.1f agent %d %.1f" % (t, victims.pop(), rng.uniform(1.0, 4.0)))
    else:
        print("%.1f disk 0 %s" % (t, disk_s))
EOF

# The disk fault, in one process so that its times are exact: `fault.py PID LIMIT SECONDS` sets
# the core's file-size limit, samples /health every 0.1 s for SECONDS (503s counted), lifts the
# limit and polls /health until it answers 200 again (at most 15 s); it prints
# "SAMPLES N503 FIRST_503_S RECOVERY_S" (null when never).
cat >"$RUN_DIR/fault.py" <<EOF
import http.client, ssl, subprocess, sys, time
ctx = ssl.create_default_context(cafile="$CA")
headers = {"Authorization": "Bearer $TOKEN"}
conn = None
def health():
    # One keep-alive connection, a new one after any failure; None: no answer.
    global conn
    try:
        if conn is None:
            conn = http.client.HTTPSConnection("127.0.0.1", $PORT, context=ctx, timeout=2)
        conn.request("GET", "/health", headers=headers)
        r = conn.getresponse()
        r.read()
        return r.status
    except Exception:
        conn = None
        return None
def fsize(pid, soft):
    subprocess.run(["prlimit", "--pid=%s" % pid, "--fsize=%s:unlimited" % soft], check=True)
pid, limit, window = sys.argv[1], sys.argv[2], float(sys.argv[3])
health()
fsize(pid, limit)
start = time.monotonic()
samples = n503 = 0
first = None
while time.monotonic() - start < window:
    samples += 1
    if health() == 503:
        n503 += 1
        first = first if first is not None else time.monotonic() - start
    time.sleep(0.1)
fsize(pid, "unlimited")
lifted = time.monotonic()
recovered = None
while recovered is None and time.monotonic() - lifted < 15:
    if health() == 200:
        recovered = time.monotonic() - lifted
    else:
        time.sleep(0.05)
fmt = lambda v: "null" if v is None else "%.2f" % v
print(samples, n503, fmt(first), fmt(recovered))
EOF

INCARNATION=0
start_core() {
  INCARNATION=$((INCARNATION + 1))
  # SIGXFSZ ignored and inherited through exec: a write past the file-size limit fails with
  # EFBIG instead of killing the core. $! is the core itself after the exec.
  NO_COLOR=1 sh -c "trap '' XFSZ; exec \"\$0\" \"\$@\"" "$BIN/xface-core" \
    --bind "127.0.0.1:${PORT}" --data-dir "$DATA" \
    --scenario "$SCENARIO" --seed "$SEED" --model "$MODEL" --prior "$PRIOR" \
    --tls-cert "$KIT/core/core.pem" --tls-key "$KIT/core/core.key" \
    --token-file "$KIT/core/tokens" --protect-reads \
    --round-deadline-s 5 --agent-timeout-s 10 >"$RUN_DIR/core-$INCARNATION.log" 2>&1 &
  CORE_PID=$!
  for _ in $(seq 300); do
    [[ "$(code /health)" == 200 ]] && return 0
    kill -0 "$CORE_PID" 2>/dev/null || break
    sleep 0.1
  done
  tail -20 "$RUN_DIR/core-$INCARNATION.log"
  fail "core incarnation $INCARNATION did not come up (see $RUN_DIR/core-$INCARNATION.log)"
}

start_agent() {
  local id="$1"
  "$BIN/xface-agent" --id "$id" --core "$URL" --scenario "$SCENARIO" --seed "$SEED" \
    --ca "$KIT/agent-$id/ca.pem" --token "$(tr -d '[:space:]' <"$KIT/agent-$id/token")" \
    --loss "$LOSS" --tick-ms "$TICK_MS" --data-dir "$RUN_DIR/agent-$id" --settle-s 6 --json \
    >"$RUN_DIR/agent-$id.json" 2>>"$RUN_DIR/agent-$id.log" &
  AGENT_PID[$id]=$!
}

echo "chaos run: $SCENARIO, $AGENTS agents, loss $LOSS, $TICK_MS ms per tick ($TICKS ticks), mission seed $SEED"
echo "fault schedule (CHAOS_SEED=$CHAOS_SEED; seconds after the agents start, kind, agent, pause/window s):"
sed 's/^/  /' "$RUN_DIR/schedule"

start_core
T0="$(now)"
for id in $(seq "$AGENTS"); do start_agent "$id"; done

FIG="$RUN_DIR/figures"
: >"$FIG"
core_kills=0
agent_kills=0
while read -r at kind victim pause; do
  python3 -c "import sys, time; time.sleep(max(0.0, float(sys.argv[1]) - (time.time() - float(sys.argv[2]))))" "$at" "$T0"
  case "$kind" in
    core)
      t="$(since "$T0")"
      kill -9 "$CORE_PID"
      wait "$CORE_PID" 2>/dev/null || true
      killed="$(now)"
      core_kills=$((core_kills + 1))
      sleep "$pause"
      start_core
      echo "core_kill t=${t}s down=$(since "$killed")s incarnation=$INCARNATION" | tee -a "$FIG"
      ;;
    agent)
      t="$(since "$T0")"
      kill -9 "${AGENT_PID[$victim]}"
      wait "${AGENT_PID[$victim]}" 2>/dev/null || true
      agent_kills=$((agent_kills + 1))
      sleep "$pause"
      start_agent "$victim"
      echo "agent_kill t=${t}s agent=$victim down=${pause}s" | tee -a "$FIG"
      ;;
    disk)
      t="$(since "$T0")"
      seg="$(find "$DATA" -maxdepth 1 -name 'journal-*.log' | sort | tail -1)"
      limit="$(stat -c %s "$seg")"
      fail_before="$(metric xface_journal_failures_total)"
      rec_before="$(metric xface_store_recoveries_total)"
      python3 "$RUN_DIR/fault.py" "$CORE_PID" "$limit" "$pause" >"$RUN_DIR/fault-out"
      read -r samples n503 first503 recovered <"$RUN_DIR/fault-out"
      [[ "$recovered" != null ]] || recovered=""
      refused="$(grep -c 'xface_core::error: request failed' "$RUN_DIR/core-$INCARNATION.log" || true)"
      [[ -n "$recovered" ]] || fail "the core did not recover within 15 s of the disk's return"
      jf=$(python3 -c "import sys; print(int(float(sys.argv[1]) - float(sys.argv[2] or 0)))" "$(metric xface_journal_failures_total)" "$fail_before")
      rc=$(python3 -c "import sys; print(int(float(sys.argv[1]) - float(sys.argv[2] or 0)))" "$(metric xface_store_recoveries_total)" "$rec_before")
      echo "disk_fault t=${t}s window=${pause}s limit=${limit}B health_samples=$samples http_503=$n503 writes_refused_503=$refused first_503_after=${first503}s journal_failures=$jf recoveries=$rc recovery_s=$recovered" | tee -a "$FIG"
      echo "$pause $n503 $jf $rc $recovered $samples $first503 $refused" >"$RUN_DIR/disk"
      ;;
  esac
done <"$RUN_DIR/schedule"

echo "faults done at t=$(since "$T0")s; waiting for the agents to finish..."
deadline=$(($(date +%s) + 600 + TICKS * TICK_MS / 1000 * 2))
failed=0
finished=0
for id in $(seq "$AGENTS"); do
  pid="${AGENT_PID[$id]}"
  while kill -0 "$pid" 2>/dev/null && (($(date +%s) < deadline)); do sleep 0.5; done
  if kill -0 "$pid" 2>/dev/null; then
    echo "agent $id did not finish in time"
    failed=$((failed + 1))
    continue
  fi
  if wait "$pid"; then
    finished=$((finished + 1))
  else
    echo "agent $id failed (exit $?): $(tail -3 "$RUN_DIR/agent-$id.log")"
    failed=$((failed + 1))
  fi
  AGENT_PID[$id]=""
done
echo "agents done at t=$(since "$T0")s: $finished finished, $failed failed"
get /status >"$RUN_DIR/status.json" || fail "no /status at the end"
get /coverage >"$RUN_DIR/coverage.json" || fail "no /coverage at the end"

INPROCESS="$RUN_DIR/inprocess.json"
echo '{}' >"$INPROCESS"
if ((INPROCESS_RUNS > 0)); then
  echo "in-process reference: xface-eval --scenario $SCENARIO --policy ddqn:$MODEL --runs $INPROCESS_RUNS --seed 7 --json"
  "$BIN/xface-eval" --scenario "$SCENARIO" --policy "ddqn:$MODEL" --runs "$INPROCESS_RUNS" --seed 7 --json \
    >"$INPROCESS" 2>"$RUN_DIR/inprocess.log" || fail "xface-eval failed (see $RUN_DIR/inprocess.log)"
fi

python3 - "$RUN_DIR" "$AGENTS" "$core_kills" "$agent_kills" "$finished" "$INCARNATION" "$SURVIVORS" <<'EOF'
import glob, json, math, os, re, sys
run, agents, core_kills, agent_kills, finished, incarnations, survivors = sys.argv[1:]
agents, finished = int(agents), int(finished)
status = json.load(open(os.path.join(run, "status.json")))
coverage = json.load(open(os.path.join(run, "coverage.json")))
rows = {a["id"]: a for a in status["agents"]}
lost = duplicated = pending = 0
acked_reports = acked_scans = applied = 0
agent_resumed = {}
print("%5s %8s %8s %8s %8s %9s %10s" % ("agent", "acked_seq", "core_seq", "reports", "scans", "core_scans", "start_tick"))
for i in range(1, agents + 1):
    try:
        s = json.load(open(os.path.join(run, "agent-%d" % i, "summary.json")))
    except OSError:
        print("agent %d wrote no summary.json" % i)
        lost += 1
        continue
    row = rows.get(i, {"last_seq": 0, "reports": 0, "scans": 0, "scans_applied": 0})
    if s["start_tick"] > 0:
        agent_resumed[str(i)] = s["start_tick"]
    print("%5d %8d %8d %8d %8d %9d %10d" % (i, s["acked_seq"], row["last_seq"], s["acked_reports"],
          s["acked_scans"], row["scans"], s["start_tick"]))
    pending += s["pending_reports"]
    # Acknowledged by the core but not in its state: lost; in its state more often: duplicated.
    for mine, core in ((s["acked_scans"], row["scans"]), (s["acked_reports"], row["reports"])):
        lost += max(0, mine - core)
        duplicated += max(0, core - mine)
    if s["acked_seq"] != row["last_seq"]:
        print("agent %d: acknowledged seq %d, the core's %d" % (i, s["acked_seq"], row["last_seq"]))
        lost += 1
    acked_reports += s["acked_reports"]
    acked_scans += s["acked_scans"]
    applied += row["scans_applied"]
if status["reports"] != acked_reports:
    print("core report total %d against %d acknowledged" % (status["reports"], acked_reports))
    lost += max(0, acked_reports - status["reports"])
    duplicated += max(0, status["reports"] - acked_reports)
on_map = sum(coverage["scans"])
lost += max(0, applied - on_map)
duplicated += max(0, on_map - applied)
print("scans applied by the core %d, on the map (sum of per-cell scan counts) %d" % (applied, on_map))
cuts = []
for k in range(1, int(incarnations) + 1):
    text = re.sub(r"\x1b\[[0-9;]*m", "", open(os.path.join(run, "core-%d.log" % k), errors="replace").read())
    for line in text.splitlines():
        if "torn journal tail truncated" in line:
            m = re.search(r"dropped=(\d+)", line)
            cuts.append(int(m.group(1)) if m else -1)
            print("core incarnation %d: %s" % (k, line.strip()))
figures = open(os.path.join(run, "figures")).read().split("\n")
core_down = [float(re.search(r"down=([0-9.]+)s", l).group(1)) for l in figures if l.startswith("core_kill")]
disk = open(os.path.join(run, "disk")).read().split() if os.path.exists(os.path.join(run, "disk")) else None
inproc = json.load(open(os.path.join(run, "inprocess.json")))
found = inproc.get("survivors_found")
ref = {"mean": found["mean"], "ci95": found["ci95"]} if found else None
within = None
if found:
    # The 95 % interval of the in-process mean (never narrower than the one-survivor grain).
    half = max(found["ci95"], 0.5)
    within = abs(status["confirmed_survivors"] - found["mean"]) <= half
out = {
    "core_kills": int(core_kills),
    "core_restarts_ok": int(incarnations) - 1,
    "core_down_s": core_down,
    "agent_kills": int(agent_kills),
    "agents_resumed_at_tick": agent_resumed,
    "disk_fault_s": float(disk[0]) if disk else 0,
    "http_503_seen": int(disk[1]) if disk else 0,
    "health_samples": int(disk[5]) if disk else 0,
    "writes_refused_503": int(disk[7]) if disk else 0,
    "first_503_s": (None if disk[6] == "null" else float(disk[6])) if disk else None,
    "journal_failures": int(disk[2]) if disk else 0,
    "recoveries": int(disk[3]) if disk else 0,
    "recovery_s": float(disk[4]) if disk else None,
    "torn_tail_cuts": len(cuts),
    "torn_tail_bytes": cuts,
    "acked_reports": acked_reports,
    "acked_scans": acked_scans,
    "scans_applied": applied,
    "scans_on_map": on_map,
    "pending_reports": pending,
    "lost": lost,
    "duplicated": duplicated,
    "confirmed": status["confirmed_survivors"],
    "survivors": int(survivors),
    "inprocess_confirmed": ref,
    "confirmed_within_ci": within,
    "coverage_ratio": round(status["coverage_ratio"], 4),
    "agents_finished": finished,
}
ok = lost == 0 and duplicated == 0 and pending == 0 and finished == agents
out["ok"] = ok
print(json.dumps(out))
sys.exit(0 if ok else 1)
EOF
