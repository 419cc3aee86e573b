# Shell helpers of deploy/teams.sh and deploy/teams-loadgen.sh (sourced, not run).

# port: prints a free TCP port on 127.0.0.1.
port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

# render TEMPLATE OUT KEY=VALUE...: fills {{KEY}} placeholders.
render() {
  local tpl="$1" out="$2"; shift 2
  python3 - "$tpl" "$out" "$@" <<'EOF'
import sys
text = open(sys.argv[1]).read()
for kv in sys.argv[3:]:
    k, v = kv.split("=", 1)
    text = text.replace("{{" + k + "}}", v.replace("\\n", "\n"))
assert "{{" not in text, "unfilled placeholder"
open(sys.argv[2], "w").write(text)
EOF
}

# wait_port PORT: waits up to 10 s until something listens on 127.0.0.1:PORT.
wait_port() { for _ in $(seq 100); do (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null && return 0; sleep 0.1; done; return 1; }
