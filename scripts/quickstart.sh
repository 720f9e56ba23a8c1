#!/usr/bin/env bash
# The main job, end to end: train a DAC-GPI agent on Pointmass2D (velocity task,
# `quick` preset, about 3 minutes here with the build: measured 3 min 18 s on 2026-12-14), export the core's weight blob,
# and fly it in the firmware simulator on the mixture task it was never trained on.
# Override with e.g. ENV=pointer2d AGENT=dac PRESET=tiny RUN=runs/mine ./scripts/quickstart.sh
set -euo pipefail
cd "$(dirname "$0")/.."
ENV=${ENV:-pointmass2d}
AGENT=${AGENT:-dacgpi}
PRESET=${PRESET:-quick}
SEED=${SEED:-1}
RUN=${RUN:-runs/quickstart-$ENV-$AGENT-$PRESET}
RULE=${RULE:-$AGENT}

echo "== build (release)"
cargo build --release -q -p sfcomp-trainer -p sfcomp-firmware-sim

if [ -f "$RUN/checkpoint.safetensors" ] || [ -f "$RUN/config.toml" ]; then
  echo "== train: resuming $RUN"
  ./target/release/sfcomp train --resume --out "$RUN"
else
  echo "== train: $AGENT on $ENV, preset $PRESET, seed $SEED -> $RUN"
  ./target/release/sfcomp train --env "$ENV" --agent "$AGENT" --preset "$PRESET" --seed "$SEED" --out "$RUN"
fi

echo "== evaluate on the mixture task, against a uniform-random policy"
./target/release/sfcomp eval --run "$RUN" --random

echo "== export the blob"
./target/release/sfcomp export --run "$RUN" -o "$RUN/model.sfc"

if [ "$AGENT" = sac ]; then RULE_ARGS=(); else RULE_ARGS=(--rule "$RULE"); fi
echo "== fly it in the firmware simulator (60 Hz loop, nav/hover switch at 3 m on board)"
./target/release/sfcomp-firmware-sim run --model "$RUN/model.sfc" "${RULE_ARGS[@]}" --task mixture --episodes 5 --seed "$SEED"
