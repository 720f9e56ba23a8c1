#!/usr/bin/env bash
# Builds the live viewer's WebAssembly module: sfcomp-core and the viewer's
# scene (crate viewer/) for wasm32-unknown-unknown, with 128-bit SIMD and no
# fused multiply-add. `sfcomp view` serves it with the page.
#
# rustup has no wasm32 target here, so this takes the route of the
# Cortex-M4F image: Debian's rustc-web builds the standard library from its
# source (-Zbuild-std) and lld-22's wasm-ld links. Missing Debian packages
# are named with the apt-get command and installed only with your consent
# (asked on a terminal, or up front with --install or SFCOMP_INSTALL=yes).
#
# Writes target/viewer/sfcomp_viewer.wasm (build folder target/viewer/build).
#
# Usage: bash scripts/build-viewer.sh [--install]
#        bash scripts/build-viewer.sh --packages   (prints the Debian packages it needs)
set -euo pipefail
PACKAGES="rustc-web cargo-web rust-web-src lld-22"
# shellcheck source=packages.sh
source "$(dirname "$0")/packages.sh"
script_options build-viewer.sh "bash scripts/build-viewer.sh [--install | --packages]" "$PACKAGES" "$@"
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT=$ROOT/target/viewer
# shellcheck disable=SC2086
ensure_packages build-viewer.sh $PACKAGES

echo "== viewer: sfcomp-viewer for wasm32-unknown-unknown ($(/usr/bin/rustc --version))"
mkdir -p "$OUT"
# No debug info (the module would be 10 times larger); panics abort (there is
# no unwinding in the browser, and nothing in the viewer panics on input).
RUSTC=/usr/bin/rustc RUSTC_BOOTSTRAP=1 \
  CARGO_PROFILE_RELEASE_DEBUG=0 CARGO_PROFILE_RELEASE_PANIC=abort \
  RUSTFLAGS="-C target-feature=+simd128 -C linker=wasm-ld-22" \
  /usr/bin/cargo build -q --release -p sfcomp-viewer --lib --target wasm32-unknown-unknown \
  -Zbuild-std=std,panic_abort --target-dir "$OUT/build"
# Written under a temporary name, then renamed: a server never reads half a module.
cp "$OUT/build/wasm32-unknown-unknown/release/sfcomp_viewer.wasm" "$OUT/sfcomp_viewer.wasm.tmp"
mv "$OUT/sfcomp_viewer.wasm.tmp" "$OUT/sfcomp_viewer.wasm"
echo "wrote target/viewer/sfcomp_viewer.wasm ($(stat -c %s "$OUT/sfcomp_viewer.wasm") bytes); serve it with: sfcomp view --model M"
