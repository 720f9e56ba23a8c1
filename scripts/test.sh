#!/usr/bin/env bash
# Every test of the workspace (the README's test command; .ci/run calls it).
#
# Two cargo invocations, on purpose: firmware-sim's tests claim the firmware's
# arithmetic (separate multiply and add, as on a Cortex-M4F), and cargo unifies
# features across the packages of one build, so a workspace-wide build would
# hand firmware-sim the core with the trainer's fused multiply-add (its
# `firmware_arithmetic_is_separate_multiply_add` test then fails). Firmware-sim
# goes first, so that its binary (which the README's command test runs) is
# built from this tree. Each builds the libraries, binaries and tests, not the
# examples and benchmarks (clippy's `--all-targets` checks that they compile),
# then runs the documentation's examples. Extra arguments go to every run,
# e.g. `-- --nocapture`.
set -euo pipefail
cd "$(dirname "$0")/.."
for packages in "-p sfcomp-firmware-sim" "--workspace --exclude sfcomp-firmware-sim"; do
  # shellcheck disable=SC2086 # two words each, on purpose
  cargo test $packages --lib --bins --tests "$@"
  # shellcheck disable=SC2086
  cargo test $packages --doc "$@"
done
