#!/usr/bin/env bash
# Installs (when missing) what the browser tests need: Debian's chromium, wrk (for the
# server benchmark) and ffmpeg (`protosac video`'s MP4 path, which the video test takes when
# ffmpeg is there), and npm's playwright-core into tests/browser/node_modules. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
need=()
[ -x /usr/bin/chromium ] || need+=(chromium)
command -v wrk >/dev/null 2>&1 || need+=(wrk)
command -v ffmpeg >/dev/null 2>&1 || need+=(ffmpeg)
if [ ${#need[@]} -gt 0 ]; then
  echo "setup: apt-get install ${need[*]}" >&2
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  $SUDO apt-get update -qq >/dev/null 2>&1 || true
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi
if [ ! -f tests/browser/node_modules/playwright-core/package.json ]; then
  echo "setup: npm install playwright-core (tests/browser)" >&2
  (cd tests/browser && npm install --silent --no-audit --no-fund >/dev/null)
fi
