#!/usr/bin/env bash
# Creates (when missing) the versioned Python venv that holds the PyTorch that tch 0.26 links
# against, plus the Python tools the test suite uses (Gymnasium reference for env parity).
# Kept outside the work tree so fresh clones and CI reuse it.
set -euo pipefail
TORCH_VERSION=2.13.0
VENV="${PROTOSAC_VENV:-$HOME/.cache/protosac/torch-$TORCH_VERSION}"
STAMP="$VENV/.protosac-ready"
want_extras="${1:-}"

if [ ! -f "$STAMP" ]; then
  echo "setup: creating $VENV (pip torch==$TORCH_VERSION, ~4.7 GB, ~80 s)" >&2
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --upgrade pip
  "$VENV/bin/pip" install --quiet "torch==$TORCH_VERSION" numpy
  touch "$STAMP"
fi
# Python packages the test suite and its fixture scripts use (Gymnasium for env parity; the
# MCAP and Rerun readers for recordings; schemathesis for the server); the stamp names their hash, so
# changing the list reinstalls.
TEST_REQS=("gymnasium==1.4.0" "pygame==2.6.1" "mcap==1.6.0" "rerun-sdk==0.36.3" "schemathesis==4.32.5" "hypothesis==6.173.2")
TEST_STAMP="$VENV/.protosac-test-$(printf '%s\n' "${TEST_REQS[@]}" | md5sum | cut -c1-12)"
if [ "$want_extras" = "--test" ] && [ ! -f "$TEST_STAMP" ]; then
  echo "setup: installing test tools into $VENV (${TEST_REQS[*]})" >&2
  "$VENV/bin/pip" install --quiet "${TEST_REQS[@]}"
  touch "$TEST_STAMP"
fi
echo "$VENV"
