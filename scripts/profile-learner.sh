#!/usr/bin/env bash
# Where a learner update's time goes: samples `sfcomp bench train` with perf
# (DWARF call stacks), keeps the samples taken in the learner on any thread, and
# splits them by the update's stage (targets, critic, policy, temperature,
# Adam) and by the kind of work (matrix products, the fused row kernels,
# memory fills and copies, allocation, math functions).
#
#   scripts/profile-learner.sh [--agent dac|sac|...] [--env pointmass2d] [--seconds 4]
#
# Needs perf (Debian's linux-perf) and python3, and a release binary
# ($SFCOMP, else target/release/sfcomp). Prints two tables, in percent of the
# update's samples.
set -euo pipefail
agent=dac env=pointmass2d seconds=4
usage() { echo "profile-learner.sh: $1 (see --help)" >&2; exit 2; }
while [ $# -gt 0 ]; do
    case "$1" in
        --agent|--env|--seconds)
            [ $# -ge 2 ] || usage "$1 needs a value"
            case "$1" in --agent) agent=$2 ;; --env) env=$2 ;; --seconds) seconds=$2 ;; esac
            shift 2 ;;
        -h|--help) sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) usage "unknown option '$1'" ;;
    esac
done
# $SFCOMP as the caller gave it (relative to the caller's folder), then the
# repository root, where the default binary is.
bin=${SFCOMP:-}
[ -z "$bin" ] || bin=$(realpath -- "$bin")
cd "$(dirname "$0")/.."
bin=${bin:-target/release/sfcomp}
for tool in perf python3; do
    command -v "$tool" >/dev/null || { echo "profile-learner.sh: $tool not found (Debian: linux-perf, python3)" >&2; exit 1; }
done
[ -x "$bin" ] || { echo "profile-learner.sh: no binary at $bin (cargo build --release -p sfcomp-trainer, or set SFCOMP)" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
if ! perf record -q --call-graph dwarf,32768 -F 250 -o "$tmp/perf.data" \
    "$bin" bench train --agent "$agent" --env "$env" --seconds "$seconds" --batch-sizes 4096 >"$tmp/bench.txt" 2>&1; then
    cat "$tmp/bench.txt" >&2
    echo "profile-learner.sh: perf record or the benchmark failed (output above)" >&2
    exit 1
fi
grep -E "^(FMA|updates|multiply)" "$tmp/bench.txt" || true
perf script -i "$tmp/perf.data" -F ip,sym >"$tmp/stacks.txt" 2>"$tmp/script.err" || {
    cat "$tmp/script.err" >&2
    exit 1
}
python3 - "$tmp/stacks.txt" <<'PY'
import collections, re, sys
STAGES = [("targets", r"learner::targets::"), ("critic", r"learner::critic::"),
          ("policy", r"learner::policy::"), ("temperature", r"learner::temperature::"),
          ("adam", r"learning::adam::")]
def kind(leaf, stack):
    if "gemm" in leaf or any("gemm_f32::microkernel" in f for f in stack[:3]):
        return "matrix products (candle/gemm)"
    if re.search(r"memset|memmove|memcpy", leaf):
        return "memory fill and copy"
    if re.search(r"(^|_)(malloc|calloc|realloc|free)(@|$)|_int_(malloc|free)|malloc_consolidate|unlink_chunk", leaf):
        return "allocation"
    if re.search(r"expm1f|expf|tanhf|logf|log1pf|math::", leaf):
        return "math functions (exp, tanh, log)"
    if re.search(r"kernels::layer_norm", " ".join(stack[:6])):
        return "LayerNorm + ReLU row kernels"
    if re.search(r"learning::kernels", " ".join(stack[:6])):
        return "other row kernels (SiLU, heads, sums)"
    return "other"
total = 0
stage, kinds, pair = collections.Counter(), collections.Counter(), collections.Counter()
for block in open(sys.argv[1]).read().split("\n\n"):
    frames = [l.strip().split(" ", 1)[1] if " " in l.strip() else l.strip()
              for l in block.strip().splitlines() if l.strip()]
    # An update's work on any worker thread: the calling thread's stacks hold
    # Learner::update, the other workers' (rayon jobs) the stage's closures.
    if not frames or not any(re.search(r"sfcomp_trainer::learning::(learner|adam)::", f) for f in frames):
        continue
    total += 1
    st = next((name for f in frames for name, pat in STAGES if re.search(pat, f)), "other")
    k = kind(frames[0], frames)
    stage[st] += 1; kinds[k] += 1; pair[(st, k)] += 1
if not total:
    sys.exit("profile-learner.sh: no samples in the learner (perf without DWARF unwinding?)")
print(f"\n{total} samples in the learner, all threads\n\n| stage | % |\n| --- | ---: |")
for k, v in stage.most_common(): print(f"| {k} | {100*v/total:.1f} |")
print("\n| kind of work | % |\n| --- | ---: |")
for k, v in kinds.most_common(): print(f"| {k} | {100*v/total:.1f} |")
print("\n| stage | kind of work | % |\n| --- | --- | ---: |")
for (s, k), v in pair.most_common(12): print(f"| {s} | {k} | {100*v/total:.1f} |")
PY
