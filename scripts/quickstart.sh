#!/usr/bin/env bash
# The main job, end to end: train a DAC-GPI agent on Pointmass2D (velocity task,
# `quick` preset: 128 robots, 10 episodes), evaluate it on the mixture task it was
# never trained on (against uniform random actions), export the core's weight blob,
# and fly it in the firmware simulator. The first run builds both binaries in the dev
# profile (optimised; the root Cargo.toml), the build `bash scripts/test.sh` then reuses
# instead of compiling the tree a second time; that takes longer than the training
# (README, "Set-up", has measured times). For long runs and timings build release
# (`cargo build --release`): it trains faster (docs/benchmarks.md, "The dev profile").
# Running it again reuses the run folder: a finished run (model.sfc present) is
# evaluated, exported and flown again without training; an interrupted one resumes
# from its checkpoint. Remove the folder to train from scratch.
# Override with e.g. ENV=pointer2d AGENT=dac PRESET=tiny RUN=runs/mine ./scripts/quickstart.sh
set -euo pipefail
cd "$(dirname "$0")/.."
ENV=${ENV:-pointmass2d}
AGENT=${AGENT:-dacgpi}
PRESET=${PRESET:-quick}
SEED=${SEED:-1}
RUN=${RUN:-runs/quickstart-$ENV-$AGENT-$PRESET}
RULE=${RULE:-$AGENT}

# Two builds, as in scripts/test.sh: the simulator on the core without fused
# multiply-add (the firmware's arithmetic), the trainer with it.
echo "== build (dev profile, optimised: the binaries the tests run)"
cargo build -q -p sfcomp-firmware-sim
cargo build -q -p sfcomp-trainer
BIN=./target/debug

if [ -f "$RUN/model.sfc" ]; then
  echo "== train: $RUN is a finished run (it holds model.sfc); not training again"
  echo "   (remove $RUN to train from scratch, or extend it: sfcomp train --resume --out $RUN --episodes N)"
elif [ -f "$RUN/checkpoint/state.safetensors" ]; then
  echo "== train: $RUN was interrupted; resuming it from its checkpoint"
  "$BIN"/sfcomp train --resume --out "$RUN"
else
  echo "== train: $AGENT on $ENV, preset $PRESET, seed $SEED -> $RUN"
  "$BIN"/sfcomp train --env "$ENV" --agent "$AGENT" --preset "$PRESET" --seed "$SEED" --out "$RUN"
fi

echo "== evaluate on the mixture task, against a uniform-random policy"
"$BIN"/sfcomp eval --run "$RUN" --random

echo "== export the blob (the run's latest checkpoint; the run's own model.sfc is the same networks)"
"$BIN"/sfcomp export --run "$RUN" -o "$RUN/exported.sfc"

if [ "$AGENT" = sac ]; then RULE_ARGS=(); else RULE_ARGS=(--rule "$RULE"); fi
echo "== fly it in the firmware simulator (60 Hz loop, nav/hover switched on board at the blob's 3 m;"
echo "   episodes end at the first failure, so returns differ from eval's: docs/robots.md)"
"$BIN"/sfcomp-firmware-sim run --model "$RUN/exported.sfc" "${RULE_ARGS[@]}" --task mixture --episodes 5 --seed "$SEED"
