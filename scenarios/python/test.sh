#!/usr/bin/env bash
# The Python package's checks: build the wheel, install it into a fresh venv, run ruff and
# the pytest suite (PettingZoo's and Gymnasium's own API checks among them).
#
#   scenarios/python/test.sh [PROFILE]     # PROFILE: release (default) or dev
#
# With XFACE_WHEEL_DIR set, the wheel already built there is installed instead (.ci/run
# builds it itself, with the dev profile that reuses the debug build). The evaluation test
# compares with the xface-eval binary: XFACE_EVAL names it, else the workspace's
# target/{debug,release}/xface-eval; with XFACE_EXTERNAL=require a missing one fails
# instead of skipping.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
PROFILE="${1:-release}"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
python3 -m venv "$WORK/venv"
PY="$WORK/venv/bin/python"
echo "-- tools into a fresh venv"
timeout 900 "$PY" -m pip install -q --disable-pip-version-check -r "$HERE/requirements-test.txt"
echo "-- ruff (lint and format)"
"$WORK/venv/bin/ruff" check "$HERE"
"$WORK/venv/bin/ruff" format --check "$HERE"
WHEELS="${XFACE_WHEEL_DIR:-}"
if [[ -z "$WHEELS" ]]; then
  echo "-- maturin build --profile $PROFILE"
  WHEELS="$WORK/dist"
  (cd "$HERE" && "$WORK/venv/bin/maturin" build --locked --profile "$PROFILE" -o "$WHEELS")
fi
"$PY" -m pip install -q --disable-pip-version-check --no-index --find-links "$WHEELS" xface
echo "-- pytest"
# From outside the source tree, so that `import xface` is the installed wheel.
cd "$WORK"
"$PY" -m pytest -q -p no:cacheprovider "$HERE/tests"
