#!/usr/bin/env bash
# Rebuild avatars/default through `avatar build` from a fresh shoot of the default actor (issue 24),
# resumable across machines (docs/realism.md, "The rebuild"):
#   - the shoot is redone where it is missing (seeded and deterministic, about 7 min on the EPYC);
#   - what builds/default/ keeps is put back first (scripts/rebuild_state.py says how): the
#     per-take fits (the dataset stage then skips the fit, about 45 min on the EPYC), the speech
#     takes' fits and encodings (the speech stage reuses those whose key still matches: about
#     5 min a take each), an unfinished trainer's checkpoint, and the finished face, speech,
#     animation, presets and renderer stages (then skipped; a face or renderer only once the
#     dataset stage has remade the dataset it was trained on, same bytes, or for a face, bytes
#     it encodes alike: another CPU kind's). Once face and renderer are kept, so are the
#     dataset's head, cameras, plates and parameters (what the later stages read, a few MB),
#     and neither the detection nor the dataset stage runs again;
#   - the speech takes (more speech for the animation model, filmed by the front camera) are
#     shot on until the capture holds SPEECH_TAKES of them (default below; raise it to add more:
#     only the new ones are shot, fitted and encoded, and the animation stage is redone);
#   - every stage after that resumes from the work folder as `avatar build` does;
#   - TARGET=renderer runs only the stages the renderer needs (`avatar build --target`): on a
#     fresh machine, train it while the dataset is on disk (SPEECH_TAKES=0 skips the speech
#     shoot, which it does not need);
#   - PRESET_NAMES="style-1=neutral style-2=happy ..." names the style presets (the names that
#     benchmarks/eval_build.py prints from the hidden styles); a change redoes only the presets,
#     the export and the proof.
# Run it in the background (nohup scripts/rebuild_default.sh > runs/rebuild-default.log 2>&1 &);
# `scripts/rebuild_default.sh --save` copies what the next machine needs back into builds/default/,
# with an unfinished trainer's last checkpoint (animation-run/, renderer-run/).
set -euo pipefail
cd "$(dirname "$0")/.."
CAPTURE=runs/default-capture
WORK=runs/default-rebuilt.build
SAVED=builds/default
SPEECH_TAKES=${SPEECH_TAKES:-24}  # of 1600 frames (64 s) each
ARGS=()
for pair in ${PRESET_NAMES:-}; do ARGS+=(--preset-name "$pair"); done
[ -n "${TARGET:-}" ] && ARGS+=(--target "$TARGET")
if [ "${1:-}" = "--save" ]; then
  .venv/bin/python scripts/rebuild_state.py save "$WORK" "$SAVED"
  du -sh "$SAVED"/*
  exit 0
fi
if [ ! -f "$CAPTURE.done" ]; then
  rm -rf "$CAPTURE"
  .venv/bin/avatar synth --config cpu --actor default --out "$CAPTURE"
  touch "$CAPTURE.done"
fi
SHOT=0
[ -d "$CAPTURE/speech" ] && SHOT=$(find "$CAPTURE/speech" -mindepth 1 -maxdepth 1 -type d | wc -l)
if [ "$SHOT" -lt "$SPEECH_TAKES" ]; then
  .venv/bin/avatar synth --config cpu --actor default --out "$CAPTURE" --append \
    --speech-takes $((SPEECH_TAKES - SHOT)) --speech-frames 1600
fi
restore() { .venv/bin/python scripts/rebuild_state.py restore "$WORK" "$SAVED"; }
[ -x .venv-landmarks/bin/python ] || make landmarks-env  # the detector's own environment
if [ -f "$SAVED/state.json" ]; then
  rc=0
  restore || rc=$?
  if [ "$rc" = 3 ]; then  # the kept face and renderer wait for the dataset they were trained on
    .venv/bin/avatar build "$CAPTURE" --out runs/default-rebuilt --config cpu --work "$WORK" \
      --target dataset
    restore || [ $? = 3 ]
  elif [ "$rc" != 0 ]; then
    exit "$rc"
  fi
fi
exec .venv/bin/avatar build "$CAPTURE" --out runs/default-rebuilt --config cpu --work "$WORK" \
  "${ARGS[@]}"
