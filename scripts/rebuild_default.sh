#!/usr/bin/env bash
# Rebuild avatars/default through `avatar build` from a fresh shoot of the default actor (issue 24),
# resumable across machines (docs/realism.md, "The rebuild"):
#   - the shoot is redone where it is missing (seeded and deterministic, about 7 min on the EPYC);
#   - the per-take fits committed in builds/default/fit/ are put back first, so the dataset stage
#     skips the fit (about 2 h of the stage on the EPYC);
#   - every stage after that resumes from the work folder as `avatar build` does.
# Run it in the background (nohup scripts/rebuild_default.sh > runs/rebuild-default.log 2>&1 &);
# `scripts/rebuild_default.sh --save` copies what the next machine needs back into builds/default/.
set -euo pipefail
cd "$(dirname "$0")/.."
CAPTURE=runs/default-capture
WORK=runs/default-rebuilt.build
SAVED=builds/default
if [ "${1:-}" = "--save" ]; then
  mkdir -p "$SAVED/fit"
  cp "$WORK"/fit/*.npz "$SAVED/fit/"
  ls -l "$SAVED/fit"
  exit 0
fi
if [ ! -f "$CAPTURE.done" ]; then
  rm -rf "$CAPTURE"
  .venv/bin/avatar synth --config cpu --actor default --out "$CAPTURE"
  touch "$CAPTURE.done"
fi
mkdir -p "$WORK/fit"
for f in "$SAVED"/fit/*.npz; do
  [ -e "$f" ] && [ ! -e "$WORK/fit/$(basename "$f")" ] && cp "$f" "$WORK/fit/"
done
exec .venv/bin/avatar build "$CAPTURE" --out runs/default-rebuilt --config cpu --work "$WORK"
