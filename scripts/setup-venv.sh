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
# Gymnasium for the bridge (`--env InvertedPendulum-v5` etc., scripts/gym_worker.py): a main
# feature, so the plain setup installs it. These are exactly the pins of
# `gymnasium[mujoco,box2d]==1.4.0`'s extras (gymnasium, mujoco, box2d, imageio) except that
# pygame 2.6.1 stands in for the extra's pygame-ce: both install the same `pygame` module
# files, and pygame 2.6.1 is what the render fixtures were made with.
GYM_REQS=("gymnasium==1.4.0" "mujoco==4.0.1" "box2d==2.3.10" "imageio==2.38.2" "pygame==2.6.1")
GYM_STAMP="$VENV/.protosac-gym-$(printf '%s\n' "${GYM_REQS[@]}" | md5sum | cut -c1-12)"
if [ ! -f "$GYM_STAMP" ]; then
  echo "setup: installing the Gymnasium bridge's packages into $VENV (${GYM_REQS[*]})" >&2
  "$VENV/bin/pip" install --quiet "${GYM_REQS[@]}"
  touch "$GYM_STAMP"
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
