#!/usr/bin/env bash
# sfcomp on an emulated Cortex-M4F (QEMU mps2-an386), end to end:
#   1. checks for the Debian packages it needs and, where some are missing,
#      names them and the apt-get command, then installs them only with your
#      consent: asked interactively (y/N), or given up front with --install
#      or SFCOMP_INSTALL=yes (what .ci/run does); without a terminal to ask on
#      and without that opt-in it stops and prints the command to run yourself,
#   2. writes the golden blobs and runs the host reference (firmware-sim/examples/m4_reference.rs),
#   3. cross-builds firmware-sim/cortex-m4 (sfcomp-core, default features) and
#      the instruction-count TCG plugin (firmware-sim/cortex-m4/plugin/insn_count.c),
#   4. flies every rule in QEMU and prints instructions per control step for each
#      rule and shape, section sizes, peak stack use, and the comparison of
#      QEMU's actions with the host's (fails on mismatch),
#   5. flashes a damaged blob into the image and checks that it fails with the
#      loader's error and a non-zero exit.
# Build outputs go to target/cortex-m4/. docs/embedded.md explains the figures.
#
# Usage: bash scripts/qemu-m4.sh [--install]
#        bash scripts/qemu-m4.sh --packages   (prints the Debian packages it needs)
set -euo pipefail
INSTALL=${SFCOMP_INSTALL:-}
PRINT_PACKAGES=
for arg in "$@"; do
  case $arg in
    --install) INSTALL=yes ;;
    --packages) PRINT_PACKAGES=yes ;;
    -h | --help)
      sed -n '2,/^# Usage/p' "$0" | sed 's/^# \{0,1\}//'
      exit 0
      ;;
    *)
      echo "qemu-m4.sh: unknown argument \`$arg' (usage: bash scripts/qemu-m4.sh [--install | --packages])" >&2
      exit 2
      ;;
  esac
done
if [[ -n $INSTALL && $INSTALL != yes ]]; then
  echo "qemu-m4.sh: SFCOMP_INSTALL must be \`yes' or unset, not \`$INSTALL'" >&2
  exit 2
fi
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT=$ROOT/target/cortex-m4
FW=$ROOT/firmware-sim/cortex-m4
# Optimisation level of the image (the release profile's is 3); e.g.
# SFCOMP_M4_OPT=s for the size-optimised build (its own build folder).
OPT=${SFCOMP_M4_OPT:-3}
BUILD=$OUT/build-o$OPT
RUN=$OUT/run-o$OPT
ELF=$BUILD/thumbv7em-none-eabihf/release/sfcomp-cortex-m4
PLUGIN=$OUT/plugin/libinsn_count.so
REPORT=$ROOT/scripts/qemu-m4-report.py
QEMU_TIMEOUT=${QEMU_TIMEOUT:-300}
export CARGO_TERM_COLOR=never

step() { printf '\n== m4: %s\n' "$*"; }

# --- 1. packages -------------------------------------------------------------
# The Rust toolchain that can build `core` for thumbv7em from source (rustup
# has no thumb target here), Debian's lld, QEMU, a C compiler for the plugin.
PACKAGES=(rustc-web cargo-web rust-web-src rust-web-llvm lld-22 qemu-system-arm gcc libc6-dev python3)
if [[ -n $PRINT_PACKAGES ]]; then
  echo "${PACKAGES[*]}"
  exit 0
fi
missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'ok installed' || missing+=("$p")
done
if ((${#missing[@]})); then
  sudo=()
  [[ $(id -u) == 0 ]] || sudo=(sudo)
  as=${sudo[*]:+sudo }
  cmd="${as}apt-get update && ${as}apt-get install --no-install-recommends ${missing[*]}"
  step "missing Debian packages: ${missing[*]}"
  echo "To install them this script runs: $cmd"
  case $INSTALL in
    yes) ;;
    "")
      if [[ -t 0 ]]; then
        read -r -p "Install them now? [y/N] " answer || answer=
        if [[ ! $answer =~ ^[yY]([eE][sS])?$ ]]; then
          echo "Nothing installed. Run the command above yourself, then this script again." >&2
          exit 1
        fi
      else
        echo "FAIL: missing packages, no terminal to ask on and no opt-in to install them." >&2
        echo "Install them yourself:  $cmd" >&2
        echo "or let this script install them:  bash scripts/qemu-m4.sh --install  (or SFCOMP_INSTALL=yes)" >&2
        exit 1
      fi
      ;;
  esac
  step "installing ${missing[*]}"
  log=$(mktemp)
  if ! { "${sudo[@]}" apt-get update -qq &&
    DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends \
      "${missing[@]}"; } >"$log" 2>&1; then
    cat "$log" >&2
    echo "FAIL: apt-get could not install ${missing[*]}" >&2
    exit 1
  fi
  rm -f "$log"
fi

# --- 2. blobs and the host reference -----------------------------------------
step "blobs (golden weights of the published reference) and host reference"
mkdir -p "$OUT/blobs" "$OUT/plugin" "$RUN"
cargo run -q -p sfcomp-tests --example golden_blob -- pm2d_regular "$OUT/blobs/pm2d.sfc"
cargo run -q -p sfcomp-tests --example golden_blob -- ptr2d_regular "$OUT/blobs/ptr2d.sfc"
cargo run -q -p sfcomp-firmware-sim --example m4_reference -- "$OUT/blobs/pm2d.sfc" "$OUT/blobs/ptr2d.sfc" \
  >"$RUN/host.txt"
echo "host: $(grep -c '^R ' "$RUN/host.txt") control steps computed"

# --- 3. cross build ----------------------------------------------------------
step "build: thumbv7em-none-eabihf image, opt-level $OPT ($(/usr/bin/rustc --version)), and QEMU plugin"
(
  cd "$FW"
  env -u RUSTFLAGS -u CARGO_ENCODED_RUSTFLAGS -u CARGO_BUILD_TARGET \
    RUSTC=/usr/bin/rustc RUSTC_BOOTSTRAP=1 CARGO_PROFILE_RELEASE_OPT_LEVEL="$OPT" \
    SFCOMP_M4_BLOB_PM2D="$OUT/blobs/pm2d.sfc" SFCOMP_M4_BLOB_PTR2D="$OUT/blobs/ptr2d.sfc" \
    /usr/bin/cargo build -q --release -Zbuild-std=core,compiler_builtins --target-dir "$BUILD"
)
qemu_major=$(qemu-system-arm --version | sed -n 's/^QEMU emulator version \([0-9]*\).*/\1/p')
api=1
((qemu_major >= 9)) && api=2
if [[ ! -f $PLUGIN || $FW/plugin/insn_count.c -nt $PLUGIN ]]; then
  gcc -shared -fPIC -O2 -Wall -Wextra -Werror -DSFCOMP_QEMU_PLUGIN_API=$api \
    -o "$PLUGIN" "$FW/plugin/insn_count.c"
fi
echo "image: $ELF"
echo "plugin: $PLUGIN (QEMU $(qemu-system-arm --version | head -1 | awk '{print $4}'), plugin API $api)"

qemu() { # ELF [extra qemu args...]
  local elf=$1
  shift
  timeout "$QEMU_TIMEOUT" qemu-system-arm -cpu cortex-m4 -machine mps2-an386 -nographic \
    -semihosting-config enable=on,target=native -kernel "$elf" "$@" </dev/null
}

# --- 4. fly and report -------------------------------------------------------
step "run in QEMU (mps2-an386, Cortex-M4 with FPU) with the instruction counter"
rc=0
qemu "$ELF" -plugin "$PLUGIN,out=$RUN/counts.txt" >"$RUN/firmware.txt" 2>"$RUN/firmware.err" || rc=$?
grep '^I ' "$RUN/firmware.txt" | sed 's/^I /  /'
if ((rc != 0)) || ! grep -qx 'I done' "$RUN/firmware.txt"; then
  cat "$RUN/firmware.err" >&2
  echo "FAIL: the firmware exited with status $rc" >&2
  exit 1
fi
echo "firmware exited with status 0"

step "figures"
python3 "$REPORT" report "$ELF" "$RUN/firmware.txt" "$RUN/counts.txt" "$RUN/host.txt" |
  tee "$RUN/report.txt"
[[ ${PIPESTATUS[0]} == 0 ]] || exit 1

# --- 5. a damaged blob -------------------------------------------------------
step "bad blob: the pm2d blob damaged in the image must be refused by the loader"
for kind in payload magic; do
  bad_elf=$RUN/bad-$kind.elf
  bad_blob=$RUN/bad-$kind.sfc
  python3 "$REPORT" corrupt "$ELF" "$OUT/blobs/pm2d.sfc" "$kind" "$bad_elf" "$bad_blob"
  expected=$(cargo run -q -p sfcomp-firmware-sim --example m4_reference -- --blob-error "$bad_blob")
  rc=0
  qemu "$bad_elf" >"$RUN/bad-$kind.txt" 2>"$RUN/bad-$kind.err" || rc=$?
  got=$(cat "$RUN/bad-$kind.err")
  echo "  $kind: exit status $rc, QEMU printed: $got"
  if ((rc == 0)) || [[ $got != "$expected" ]] || grep -qx 'I done' "$RUN/bad-$kind.txt"; then
    echo "FAIL: expected a non-zero exit and the host loader's error: $expected" >&2
    exit 1
  fi
done
echo "  both refused with the host loader's error and a non-zero exit"

step "ok (figures in $RUN/report.txt)"
