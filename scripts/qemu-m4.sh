#!/usr/bin/env bash
# sfcomp on two emulated Cortex-M4F boards (QEMU's mps2-an386 and
# netduinoplus2, the STM32F405 of the Crazyflie 2.x), end to end:
#   1. checks for the Debian packages it needs and, where some are missing,
#      names them and the apt-get command, then installs them only with your
#      consent: asked interactively (y/N), or given up front with --install
#      or SFCOMP_INSTALL=yes (what .ci/run does); without a terminal to ask on
#      and without that opt-in it stops and prints the command to run yourself,
#   2. writes the models (golden blobs, random ones) and their slot images with
#      `sfcomp export --format bin|ihex`, and damaged and erased slots,
#   3. cross-builds ONE image of firmware-sim/cortex-m4 per board (no model
#      inside: it reads the board's flash slots A and B) and the
#      instruction-count TCG plugin (firmware-sim/cortex-m4/plugin/insn_count.c),
#   4. per board, puts slot images into flash with QEMU's generic loader (raw
#      and Intel HEX), flies every rule with the newer slot (Pointmass2D, then
#      Pointer2D) and prints instructions per control step, section sizes and
#      margins, peak stack use, and the comparison of QEMU's actions with the
#      host's (firmware-sim/examples/m4_reference.rs; fails on mismatch),
#   5. per board, boots the same image on other slot contents (a new model, a
#      model with other networks (format version 3: every step compared),
#      one slot damaged, one erased, another robot, both damaged) and prints
#      `slot: CASE -> OUTCOME`, failing unless QEMU's boot report equals the
#      host's and the expected one.
# Build outputs go to target/cortex-m4/. docs/embedded.md explains the figures.
# SFCOMP=PATH runs that sfcomp binary instead of building one.
#
# Usage: bash scripts/qemu-m4.sh [--install]
#        bash scripts/qemu-m4.sh --packages   (prints the Debian packages it needs)
set -euo pipefail
# The Rust toolchain that can build `core` for thumbv7em from source (rustup
# has no thumb target here), Debian's lld, QEMU, a C compiler for the plugin.
PACKAGES=(rustc-web cargo-web rust-web-src rust-web-llvm lld-22 qemu-system-arm gcc libc6-dev python3)
# shellcheck source=packages.sh
source "$(dirname "$0")/packages.sh"
script_options qemu-m4.sh "bash scripts/qemu-m4.sh [--install | --packages]" "${PACKAGES[*]}" "$@"
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT=$ROOT/target/cortex-m4
FW=$ROOT/firmware-sim/cortex-m4
# Optimisation level of the image (the release profile's is 3); e.g.
# SFCOMP_M4_OPT=s for the size-optimised build (its own build folder).
OPT=${SFCOMP_M4_OPT:-3}
PLUGIN=$OUT/plugin/libinsn_count.so
REPORT=$ROOT/scripts/qemu-m4-report.py
QEMU_TIMEOUT=${QEMU_TIMEOUT:-300}
export CARGO_TERM_COLOR=never

step() { printf '\n== m4: %s\n' "$*"; }

# --- 1. packages -------------------------------------------------------------
ensure_packages qemu-m4.sh "${PACKAGES[@]}"

# --- 2. models and slot images ---------------------------------------------
step "models (golden weights of the published reference, random ones) and their slot images (sfcomp export)"
mkdir -p "$OUT/blobs" "$OUT/slots" "$OUT/plugin"
sfcomp_binary
cargo run -q -p sfcomp-tests --bin golden_blob -- pm2d_regular "$OUT/blobs/pm2d.sfc"
cargo run -q -p sfcomp-tests --bin golden_blob -- ptr2d_regular "$OUT/blobs/ptr2d.sfc"
# Same robot, other weights; and a robot this firmware does not fly.
cargo run -q -p sfcomp-firmware-sim --example m4_reference -- --random-blob pointmass2d regular 11 "$OUT/blobs/pm2d-new.sfc"
cargo run -q -p sfcomp-firmware-sim --example m4_reference -- --random-blob pointmass3d regular 12 "$OUT/blobs/pm3d.sfc"
# Other networks (format version 3): policy LayerNorm + tanh, SF SELU without norms.
cargo run -q -p sfcomp-firmware-sim --example m4_reference -- --random-blob pointmass2d regular 13 "$OUT/blobs/pm2d-arch.sfc" ln-tanh selu
export_slot() { # BLOB GENERATION NAME: the slot image NAME.bin and NAME.BOARD.SLOT.hex for each board and slot
  local blob=$1 gen=$2 name=$3
  "$SFCOMP" export --blob "$blob" --format bin --generation "$gen" \
    -o "$OUT/slots/$name.bin" >/dev/null
  for board in "${BOARDS[@]}"; do
    for slot in a b; do
      "$SFCOMP" export --blob "$blob" --format ihex --board "$board" \
        --slot "$slot" --generation "$gen" -o "$OUT/slots/$name.$board.$slot.hex" >/dev/null
    done
  done
}
BOARDS=(mps2-an386 netduinoplus2)
export_slot "$OUT/blobs/pm2d.sfc" 1 pm2d-g1
export_slot "$OUT/blobs/pm2d.sfc" 2 pm2d-g2
export_slot "$OUT/blobs/pm2d.sfc" 5 pm2d-g5
export_slot "$OUT/blobs/ptr2d.sfc" 1 ptr2d-g1
export_slot "$OUT/blobs/ptr2d.sfc" 3 ptr2d-g3
export_slot "$OUT/blobs/pm2d-new.sfc" 2 pm2d-new-g2
export_slot "$OUT/blobs/pm3d.sfc" 9 pm3d-g9
export_slot "$OUT/blobs/pm2d-arch.sfc" 2 pm2d-arch-g2
python3 "$REPORT" corrupt "$OUT/slots/pm2d-g5.bin" payload "$OUT/slots/pm2d-g5-damaged.bin"
python3 "$REPORT" corrupt "$OUT/slots/ptr2d-g3.bin" header "$OUT/slots/ptr2d-g3-damaged.bin"
python3 "$REPORT" erased 262144 "$OUT/slots/erased.bin"
ls -l "$OUT/slots"/*.bin | awk '{print "  " $5 " bytes  " $NF}'

# --- 3. cross build ----------------------------------------------------------
step "build: one thumbv7em-none-eabihf image per board, opt-level $OPT ($(/usr/bin/rustc --version)), and the QEMU plugin"
elf_of() { echo "$OUT/build-o$OPT-$1/thumbv7em-none-eabihf/release/sfcomp-cortex-m4"; }
for board in "${BOARDS[@]}"; do
  (
    cd "$FW"
    env -u RUSTFLAGS -u CARGO_ENCODED_RUSTFLAGS -u CARGO_BUILD_TARGET \
      RUSTC=/usr/bin/rustc RUSTC_BOOTSTRAP=1 CARGO_PROFILE_RELEASE_OPT_LEVEL="$OPT" SFCOMP_M4_BOARD="$board" \
      /usr/bin/cargo build -q --release -Zbuild-std=core,compiler_builtins --target-dir "$OUT/build-o$OPT-$board"
  )
  echo "image for $board: $(elf_of "$board")"
done
qemu_major=$(qemu-system-arm --version | sed -n 's/^QEMU emulator version \([0-9]*\).*/\1/p')
api=1
((qemu_major >= 9)) && api=2
if [[ ! -f $PLUGIN || $FW/plugin/insn_count.c -nt $PLUGIN ]]; then
  gcc -shared -fPIC -O2 -Wall -Wextra -Werror -DSFCOMP_QEMU_PLUGIN_API=$api \
    -o "$PLUGIN" "$FW/plugin/insn_count.c"
fi
echo "plugin: $PLUGIN (QEMU $(qemu-system-arm --version | head -1 | awk '{print $4}'), plugin API $api)"

# qemu BOARD A B [extra qemu args...]: boots BOARD's image with slot A and B
# written into flash by QEMU's generic loader. A slot given as NAME.bin is
# loaded raw at the slot's address; as NAME.hex, from its Intel HEX records.
qemu() {
  local board=$1 a=$2 b=$3
  shift 3
  local base_a base_b
  case $board in
    mps2-an386) base_a=0x00060000 base_b=0x000a0000 ;;
    netduinoplus2) base_a=0x08060000 base_b=0x080a0000 ;;
  esac
  local load=()
  for pair in "$a:$base_a" "$b:$base_b"; do
    local file=${pair%:*} addr=${pair##*:}
    case $file in
      *.hex) load+=(-device "loader,file=$file") ;;
      *) load+=(-device "loader,file=$file,addr=$addr,force-raw=on") ;;
    esac
  done
  timeout "$QEMU_TIMEOUT" qemu-system-arm -machine "$board" -nographic \
    -semihosting-config enable=on,target=native -kernel "$(elf_of "$board")" "${load[@]}" "$@" </dev/null
}
bin_of() { # NAME.BOARD.SLOT.hex or NAME.bin -> NAME.bin (the same slot image, raw)
  echo "${1%%.*}.bin"
}
host() { # A.bin B.bin: the host reference on the same slot images
  cargo run -q -p sfcomp-firmware-sim --example m4_reference -- "$1" "$2"
}

S=$OUT/slots
for board in "${BOARDS[@]}"; do
  RUN=$OUT/run-o$OPT-$board
  rm -rf "$RUN"
  mkdir -p "$RUN"

  # --- 4. fly both robots from the slots and report --------------------------
  step "$board: fly the newer slot (A: Pointmass2D, then B: Pointer2D, from Intel HEX) with the instruction counter"
  : >"$RUN/firmware.txt"
  : >"$RUN/counts.txt"
  : >"$RUN/host.txt"
  i=0
  for pair in "pm2d-g2.bin ptr2d-g1.bin" "pm2d-g1.$board.a.hex ptr2d-g3.$board.b.hex"; do
    read -r a b <<<"$pair"
    i=$((i + 1))
    rc=0
    qemu "$board" "$S/$a" "$S/$b" -plugin "$PLUGIN,out=$RUN/counts-$i.txt" >"$RUN/firmware-$i.txt" 2>"$RUN/firmware-$i.err" || rc=$?
    if ((rc != 0)) || ! grep -qx 'I done' "$RUN/firmware-$i.txt"; then
      cat "$RUN/firmware-$i.txt" "$RUN/firmware-$i.err" >&2
      echo "FAIL: $board: the firmware exited with status $rc" >&2
      exit 1
    fi
    grep '^B ' "$RUN/firmware-$i.txt" | sed 's/^B /  /'
    # The host reads the raw slot images (.bin) of the same models.
    host "$S/$(bin_of "$a")" "$S/$(bin_of "$b")" >"$RUN/host-$i.txt"
    cat "$RUN/firmware-$i.txt" >>"$RUN/firmware.txt"
    cat "$RUN/counts-$i.txt" >>"$RUN/counts.txt"
    cat "$RUN/host-$i.txt" >>"$RUN/host.txt"
  done
  grep '^I .* steps, ' "$RUN/firmware.txt" | sed 's/^I /  /'

  step "$board: figures"
  python3 "$REPORT" report "$(elf_of "$board")" "$RUN/firmware.txt" "$RUN/counts.txt" "$RUN/host.txt" |
    tee "$RUN/report.txt"
  [[ ${PIPESTATUS[0]} == 0 ]] || exit 1

  # --- 5. the slot cases -------------------------------------------------------
  step "$board: slot cases (the same image, other slot contents; QEMU's report must equal the host's)"
  # CASE|A|B|expected exit status|expected start of the boot line
  cases=(
    "new model in B, same robot|pm2d-g1.bin|pm2d-new-g2.bin|0|flying slot B (generation 2): newer than slot A (generation 1)"
    "other networks in B (policy LayerNorm + tanh, SF SELU)|pm2d-g1.bin|pm2d-arch-g2.$board.b.hex|0|flying slot B (generation 2): newer than slot A (generation 1)"
    "A damaged (one payload bit)|pm2d-g5-damaged.bin|ptr2d-g1.bin|0|flying slot B (generation 1): slot A refused: blob rejected by the loader: blob checksum mismatch"
    "B erased|pm2d-g1.bin|erased.bin|0|flying slot A (generation 1): slot B refused: empty (erased flash"
    "another robot in A|pm3d-g9.bin|pm2d-g1.bin|0|flying slot B (generation 1): slot A refused: blob rejected by the loader: a pointmass3d regular composition model"
    "both damaged|pm2d-g5-damaged.bin|ptr2d-g3-damaged.bin|1|safe mode: slot A refused: blob rejected by the loader: blob checksum mismatch"
  )
  for c in "${cases[@]}"; do
    IFS='|' read -r name a b want_rc want <<<"$c"
    rc=0
    qemu "$board" "$S/$a" "$S/$b" >"$RUN/case.txt" 2>"$RUN/case.err" || rc=$?
    got=$(sed -n 's/^B //p' "$RUN/case.txt")
    host "$S/$(bin_of "$a")" "$S/$(bin_of "$b")" >"$RUN/case-host.txt"
    expected=$(sed -n 's/^B //p' "$RUN/case-host.txt")
    if ((rc != want_rc)) || [[ $got != "$expected" || $got != "$want"* ]]; then
      cat "$RUN/case.txt" "$RUN/case.err" >&2
      echo "FAIL: $board, $name: exit status $rc (expected $want_rc)" >&2
      echo "  QEMU: $got" >&2
      echo "  host: $expected" >&2
      echo "  expected to start with: $want" >&2
      exit 1
    fi
    echo "slot: $name ($board) -> $got"
    if [[ $name == "other networks"* ]]; then
      # Every control step of every rule, bit for bit the host's.
      if ! diff <(grep '^R ' "$RUN/case.txt") <(grep '^R ' "$RUN/case-host.txt") >"$RUN/case.diff" ||
        ! grep -q '^R ' "$RUN/case.txt"; then
        head -20 "$RUN/case.diff" >&2
        echo "FAIL: $board, $name: QEMU's control steps differ from the host's" >&2
        exit 1
      fi
      echo "  $(grep -c '^R ' "$RUN/case.txt") control steps, every action and observation bit-for-bit the host's"
    fi
    if [[ $name == "new model"* ]]; then
      # Different weights, same robot, same start: other actions, no rebuild.
      old=$(grep -m1 '^R pm2d sfgpi 0 ' "$RUN/firmware.txt" | sed 's/.* act //')
      new=$(grep -m1 '^R pm2d sfgpi 0 ' "$RUN/case.txt" | sed 's/.* act //')
      if [[ -z $new || $old == "$new" ]]; then
        echo "FAIL: $board: the new model's first action ($new) equals the old one's ($old)" >&2
        exit 1
      fi
      echo "  first SF-GPI action: $old (slot A's model) -> $new (slot B's), same image"
    fi
  done
done

step "ok (figures in $OUT/run-o$OPT-*/report.txt)"
