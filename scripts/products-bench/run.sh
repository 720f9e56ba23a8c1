#!/usr/bin/env bash
# candle's products against faer's at the learner's shapes, one thread and
# two (docs/benchmarks.md, "faer for the learner's products").
set -euo pipefail
cd "$(dirname "$0")"
cargo build --release --quiet
for t in 1 2; do
  echo "== threads $t, load $(cut -d' ' -f1-3 /proc/loadavg)"
  RAYON_NUM_THREADS=$t ROUNDS="${ROUNDS:-12}" ./target/release/products-bench
done
