#!/usr/bin/env bash
# Installs (when missing) what the sweep tests' clusters need (cli/tests/integration/sweep.rs):
# Debian's slurm-wlm and munge (a single-node Slurm the test configures and starts itself) and
# Ray (`ray[default]`, scripts/requirements/cluster.txt) into the project's venv. Idempotent.
# Starts nothing: the tests start their own daemons and stop exactly those.
set -euo pipefail
cd "$(dirname "$0")/.."
REQ="$(pwd)/scripts/requirements"
VENV="${PROTOSAC_VENV:-$HOME/.cache/protosac/torch-2.13.0}"
need=()
for bin in slurmctld slurmd sbatch; do
  command -v "$bin" >/dev/null 2>&1 || { need+=(slurm-wlm); break; }
done
command -v munged >/dev/null 2>&1 || need+=(munge)
if [ ${#need[@]} -gt 0 ]; then
  echo "setup: apt-get install ${need[*]}" >&2
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  $SUDO apt-get update -qq >/dev/null 2>&1 || true
  # The packages' postinst would start system daemons; the tests start their own.
  DEBIAN_FRONTEND=noninteractive RUNLEVEL=1 $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi
[ -x "$VENV/bin/pip" ] || scripts/setup-venv.sh >/dev/null
CLUSTER_STAMP="$VENV/.protosac-cluster-$(cat "$REQ/cluster.txt" "$REQ/constraints.txt" | md5sum | cut -c1-12)"
if [ ! -f "$CLUSTER_STAMP" ]; then
  echo "setup: installing $(grep -v '^#' "$REQ/cluster.txt" | xargs) into $VENV" >&2
  "$VENV/bin/pip" install --quiet -r "$REQ/cluster.txt" -c "$REQ/constraints.txt"
  touch "$CLUSTER_STAMP"
fi
