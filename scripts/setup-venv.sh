#!/usr/bin/env bash
# Creates (when missing) the versioned Python venv that holds the PyTorch that tch 0.26 links
# against and the Gymnasium bridge's packages, plus (with --test) the Python tools the test
# suite uses, or (with --bench) the benchmarks' Stable-Baselines3 anchor. Kept outside the work
# tree so fresh clones and CI reuse it.
#
# What gets installed comes from the packages' own declared requirements, never from a list
# copied by hand: scripts/requirements/bridge.txt names `gymnasium[mujoco,box2d]==1.4.0` and
# pip resolves its extras; scripts/requirements/constraints.txt pins the versions we test.
# The bridge's wheels are kept in $VENV/bridge-wheels, so the test suite can build a
# Gymnasium-only venv from exactly this spec, offline (inspector-envs/tests/integration/bridge.rs).
set -euo pipefail
TORCH_VERSION=2.13.0
VENV="${PROTOSAC_VENV:-$HOME/.cache/protosac/torch-$TORCH_VERSION}"
REQ="$(cd "$(dirname "$0")" && pwd)/requirements"
CONSTRAINTS="$REQ/constraints.txt"
STAMP="$VENV/.protosac-ready"
want_extras="${1:-}"

# A stamp per spec: its name holds the hash of the files it was installed from, so changing
# a requirement or a pin installs again.
stamp() { cat "$@" | md5sum | cut -c1-12; }

if [ ! -f "$STAMP" ]; then
  echo "setup: creating $VENV (pip torch==$TORCH_VERSION, ~4.7 GB, ~80 s)" >&2
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --upgrade pip
  "$VENV/bin/pip" install --quiet -c "$CONSTRAINTS" "torch==$TORCH_VERSION" numpy
  touch "$STAMP"
fi
# Gymnasium for the bridge (`--env InvertedPendulum-v5` etc., scripts/gym_worker.py): a main
# feature, so the plain setup installs it.
GYM_STAMP="$VENV/.protosac-gym-$(stamp "$REQ/bridge.txt" "$CONSTRAINTS")"
if [ ! -f "$GYM_STAMP" ]; then
  echo "setup: installing the Gymnasium bridge into $VENV ($(grep -v '^#' "$REQ/bridge.txt" | xargs))" >&2
  rm -rf "$VENV/bridge-wheels"
  # pygame and pygame-ce install the same `pygame` module; a venv from an older setup has
  # pygame, which must go before the declared pygame-ce goes in.
  "$VENV/bin/pip" uninstall --quiet -y pygame pygame-ce >/dev/null 2>&1 || true
  "$VENV/bin/pip" download --quiet -d "$VENV/bridge-wheels" -r "$REQ/bridge.txt" -c "$CONSTRAINTS"
  "$VENV/bin/pip" install --quiet --no-index --find-links "$VENV/bridge-wheels" \
    -r "$REQ/bridge.txt" -c "$CONSTRAINTS"
  touch "$GYM_STAMP"
fi
# Python packages the test suite and its fixture scripts use (the MCAP and Rerun readers for
# recordings; schemathesis for the server).
TEST_STAMP="$VENV/.protosac-test-$(stamp "$REQ/test.txt" "$CONSTRAINTS")"
if [ "$want_extras" = "--test" ] && [ ! -f "$TEST_STAMP" ]; then
  echo "setup: installing test tools into $VENV ($(grep -v '^#' "$REQ/test.txt" | xargs))" >&2
  "$VENV/bin/pip" install --quiet -r "$REQ/test.txt" -c "$CONSTRAINTS"
  touch "$TEST_STAMP"
fi
# Stable-Baselines3, the anchor `protosac-bench throughput` measures against in the same run
# (scripts/sb3_sac.py).
BENCH_STAMP="$VENV/.protosac-bench-$(stamp "$REQ/bench.txt" "$CONSTRAINTS")"
if [ "$want_extras" = "--bench" ] && [ ! -f "$BENCH_STAMP" ]; then
  echo "setup: installing the benchmarks' anchor into $VENV ($(grep -v '^#' "$REQ/bench.txt" | xargs))" >&2
  "$VENV/bin/pip" install --quiet -r "$REQ/bench.txt" -c "$CONSTRAINTS"
  touch "$BENCH_STAMP"
fi
echo "$VENV"
