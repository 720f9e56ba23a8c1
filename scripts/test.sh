#!/usr/bin/env bash
# Every test of the workspace (the README's test command; .ci/run calls it).
#
# Two cargo invocations, on purpose: firmware-sim's tests claim the firmware's
# arithmetic (separate multiply and add, as on a Cortex-M4F), and cargo unifies
# features across the packages of one build, so a workspace-wide build would
# hand firmware-sim the core with the trainer's fused multiply-add (its
# `firmware_arithmetic_is_separate_multiply_add` test then fails). Firmware-sim
# goes first, so that its binary (which the README's command test runs) is
# built from this tree. Extra arguments go to both, e.g. `-- --nocapture`.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test -p sfcomp-firmware-sim "$@"
cargo test --workspace --exclude sfcomp-firmware-sim "$@"
