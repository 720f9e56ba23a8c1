#!/usr/bin/env bash
# The live viewer tested in a real browser (Debian's headless Chromium):
#   1. checks for the Debian packages (Chromium, and the WebAssembly
#      toolchain of build-viewer.sh) and installs missing ones only with your
#      consent (asked on a terminal, or --install / SFCOMP_INSTALL=yes),
#   2. builds the module (scripts/build-viewer.sh), `sfcomp` (or runs the
#      binary SFCOMP names), the native
#      reference (viewer/examples/reference.rs, no fused multiply-add) and
#      the golden blobs; installs Playwright into target/viewer/venv (pip),
#   3. runs scripts/viewer-test.py: the page's actions against the native
#      core's bit for bit (`viewer: N/N actions bit-exact`), a slider, damaged
#      blobs, and a screenshot (target/viewer/screenshot.png).
#
# Usage: bash scripts/viewer-test.sh [--install] [--bench SECONDS]
#        bash scripts/viewer-test.sh --packages   (prints the Debian packages it needs)
set -euo pipefail
# Its own option first; the rest are every script's.
BENCH=()
args=()
while (($#)); do
  if [[ $1 == --bench ]]; then
    [[ $# -ge 2 ]] || { echo "viewer-test.sh: --bench needs SECONDS" >&2; exit 2; }
    BENCH=(--bench "$2")
    shift 2
  else
    args+=("$1")
    shift
  fi
done
# shellcheck source=packages.sh
source "$(dirname "$0")/packages.sh"
script_options viewer-test.sh "bash scripts/viewer-test.sh [--install] [--bench SECONDS] | --packages" \
  "chromium $(bash "$(dirname "$0")/build-viewer.sh" --packages)" "${args[@]}"
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT=$ROOT/target/viewer
export CARGO_TERM_COLOR=never
ensure_packages viewer-test.sh chromium
export SFCOMP_INSTALL=${INSTALL}
bash "$ROOT/scripts/build-viewer.sh"

echo "== viewer: sfcomp, the native reference (alone: no fused multiply-add), golden blobs"
sfcomp_binary
# Built on its own so that no other crate's features reach the core; in the
# optimised dev profile (it checks bits and times nothing), where its
# 13,200 robot-steps still take seconds.
cargo build -q -p sfcomp-viewer --example reference
mkdir -p "$OUT/blobs"
cargo run -q -p sfcomp-tests --bin golden_blob -- pm2d_regular "$OUT/blobs/pm2d.sfc"
cargo run -q -p sfcomp-tests --bin golden_blob -- ptr2d_regular "$OUT/blobs/ptr2d.sfc"

echo "== viewer: Playwright (pip, into target/viewer/venv)"
[[ -x $OUT/venv/bin/python ]] || python3 -m venv "$OUT/venv"
"$OUT/venv/bin/pip" install -q playwright

echo "== viewer: headless Chromium ($(/usr/bin/chromium --version 2>/dev/null))"
"$OUT/venv/bin/python" "$ROOT/scripts/viewer-test.py" --sfcomp "$SFCOMP" \
  --assets "$OUT" --blobs "$OUT/blobs" --reference "$ROOT/target/debug/examples/reference" "${BENCH[@]}"
