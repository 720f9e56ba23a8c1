#!/usr/bin/env bash
# `sfcomp tune` and `sfcomp experiment --slurm` against the real engines,
# started and stopped by the test itself:
#   1. checks for the Debian packages (PostgreSQL, Slurm, MUNGE) and installs
#      missing ones only with your consent (asked on a terminal, or --install /
#      SFCOMP_INSTALL=yes); pip installs Optuna into target/tune/venv,
#   2. builds `sfcomp` (the tests' profile), or runs the binary SFCOMP names,
#   3. runs scripts/tune-test.py: refusals before any training (a missing
#      package, bad or unreachable storage, a bad search space), a 6-trial
#      study on SQLite with 2 workers, a study whose training fails, 2 workers
#      on a throw-away PostgreSQL cluster on 127.0.0.1 with one worker killed
#      by -9 mid-trial, and a single-node Slurm on localhost running an
#      experiment's job array and its aggregation (the same final.csv as a
#      local run) and an array of tuning workers.
#
# Usage: bash scripts/tune-test.sh [--install]
#        bash scripts/tune-test.sh --packages   (prints the Debian packages it needs)
set -euo pipefail
PACKAGES="postgresql slurm-wlm munge"
# shellcheck source=packages.sh
source "$(dirname "$0")/packages.sh"
script_options tune-test.sh "bash scripts/tune-test.sh [--install] | --packages" "$PACKAGES" "$@"
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT=$ROOT/target/tune
export CARGO_TERM_COLOR=never
# shellcheck disable=SC2086
ensure_packages tune-test.sh $PACKAGES

echo "== tune: sfcomp (optimised: the dev profile is the tests')"
sfcomp_binary

echo "== tune: Optuna into $OUT/venv (pip), and a venv without it"
mkdir -p "$OUT"
if [[ ! -x $OUT/venv/bin/python ]] || ! "$OUT/venv/bin/python" -c 'import optuna, matplotlib, psycopg' 2>/dev/null; then
  rm -rf "$OUT/venv"
  python3 -m venv "$OUT/venv"
  "$OUT/venv/bin/pip" install -q optuna matplotlib 'psycopg[binary]'
fi
[[ -x $OUT/bare/bin/python ]] || python3 -m venv --without-pip "$OUT/bare"

exec "$OUT/venv/bin/python" "$ROOT/scripts/tune-test.py" "$OUT"
