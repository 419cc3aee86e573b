#!/usr/bin/env bash
# The Python package's checks: build the wheel, install it into a fresh venv, run the pytest
# suite (PettingZoo's and Gymnasium's own API checks among them).
#
#   scenarios/python/test.sh [PROFILE]     # PROFILE: release (default) or dev (CI: reuses
#                                          # the debug build's dependencies)
#
# The evaluation test compares with the xface-eval binary: XFACE_EVAL names it, else the
# workspace's target/{debug,release}/xface-eval; with XFACE_EXTERNAL=require a missing one
# fails instead of skipping.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
PROFILE="${1:-release}"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
python3 -m venv "$WORK/venv"
PY="$WORK/venv/bin/python"
echo "-- tools into a fresh venv"
timeout 900 "$PY" -m pip install -q --disable-pip-version-check \
  maturin==1.16.0 numpy==2.4.6 gymnasium==1.4.0 pettingzoo==1.28.0 pytest==9.2.0 supersuit==3.11.0 ruff==0.17.8
echo "-- ruff (lint and format)"
"$WORK/venv/bin/ruff" check "$HERE"
"$WORK/venv/bin/ruff" format --check "$HERE"
echo "-- maturin build --profile $PROFILE"
(cd "$HERE" && "$WORK/venv/bin/maturin" build --locked --profile "$PROFILE" -o "$WORK/dist")
"$PY" -m pip install -q --disable-pip-version-check --no-index --find-links "$WORK/dist" xface
echo "-- pytest"
# From outside the source tree, so that `import xface` is the installed wheel.
cd "$WORK"
"$PY" -m pytest -q -p no:cacheprovider "$HERE/tests"
