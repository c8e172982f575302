#!/usr/bin/env bash
# Rebuild avatars/default through `avatar build` from a fresh shoot of the default actor (issue 24),
# resumable across machines (docs/realism.md, "The rebuild"):
#   - the shoot is redone where it is missing (seeded and deterministic, about 7 min on the EPYC);
#   - what builds/default/ keeps is put back first: the per-take fits (the dataset stage then
#     skips the fit, about 45 min on the EPYC), the speech takes' fits and encodings (the speech
#     stage reuses those whose key still matches: about 5 min a take each) and the outputs of
#     the finished face, animation and renderer stages with their state.json entries (those
#     stages are then skipped). The dataset stage, which the face and renderer stages read, is
#     redone until both are kept; from then on its head, cameras, plates and parameters
#     (dataset-lite/, what the later stages read, a few MB) are kept instead, and neither the
#     capture's detection nor the dataset stage runs again;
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
KEPT="face animation presets renderer"  # stage outputs small enough to commit (tens of MB in all)
SPEECH_TAKES=${SPEECH_TAKES:-24}  # of 1600 frames (64 s) each
ARGS=()
for pair in ${PRESET_NAMES:-}; do ARGS+=(--preset-name "$pair"); done
[ -n "${TARGET:-}" ] && ARGS+=(--target "$TARGET")
if [ "${1:-}" = "--save" ]; then
  mkdir -p "$SAVED/fit" "$SAVED/speech-fit" "$SAVED/speech-encoded/mirror"
  cp "$WORK"/fit/*.npz "$SAVED/fit/"
  cp "$WORK"/speech-fit/*.npz "$SAVED/speech-fit/" 2>/dev/null || true
  # the encoded speech takes (their keys say whether a later build may reuse them)
  for f in "$WORK"/speech/*.npz "$WORK"/speech/mirror/*.npz; do
    case "$f" in */params.npz|*.partial.npz|*'*'*) continue ;; esac
    sub=${f#"$WORK/speech/"}
    cmp -s "$f" "$SAVED/speech-encoded/$sub" || cp "$f" "$SAVED/speech-encoded/$sub"
  done
  .venv/bin/python - "$WORK" "$SAVED" $KEPT <<'PY'
import json, shutil, sys
from pathlib import Path
work, saved, stages = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3:]
state = json.loads((work / "state.json").read_text())
keep = {k: v for k, v in state["done"].items() if k in stages}
for stage in keep:
    shutil.rmtree(saved / stage, ignore_errors=True)
    shutil.copytree(work / stage, saved / stage)
for stage in ("animation", "renderer"):  # an unfinished trainer's last checkpoint, to resume
    run = f"{stage}-run"
    shutil.rmtree(saved / run, ignore_errors=True)
    if stage not in keep and (work / run).is_dir():
        shutil.copytree(work / run, saved / run)
        keep[run] = "resumable"
done = {k: v for k, v in keep.items() if k in stages}
lite = saved / "dataset-lite"
shutil.rmtree(lite, ignore_errors=True)
if {"face", "renderer"} <= done.keys():  # what is left reads the dataset's head, not its frames
    data = work / "dataset"
    files = ["dataset.json", "cameras.json", "backgrounds", "head", "textures",
             *(f"takes/{t.name}/{f}" for t in (data / "takes").iterdir()
               for f in ("params.npz", "phonemes.json"))]
    for rel in files:
        (lite / rel).parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree if (data / rel).is_dir() else shutil.copy2)(data / rel, lite / rel)
    done = {"capture": state["done"]["capture"], "dataset": {**state["done"]["dataset"],
            "lite": True}, **done}
    print("saved the dataset's head, cameras, plates and parameters (dataset-lite)")
(saved / "state.json").write_text(json.dumps({**state, "done": done}, indent=1) + "\n")
print("saved:", ", ".join(["fit", *keep]))
PY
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
mkdir -p "$WORK/fit" "$WORK/speech-fit" "$WORK/speech/mirror"
for kind in fit speech-fit speech-encoded speech-encoded/mirror; do
  into=${kind/speech-encoded/speech}
  for f in "$SAVED/$kind"/*.npz; do
    [ -e "$f" ] && [ ! -e "$WORK/$into/$(basename "$f")" ] && cp "$f" "$WORK/$into/"
  done
done
if [ -f "$SAVED/state.json" ]; then
  .venv/bin/python - "$WORK" "$SAVED" <<'PY'
import json, shutil, sys
from pathlib import Path
work, saved = Path(sys.argv[1]), Path(sys.argv[2])
kept = json.loads((saved / "state.json").read_text())
path = work / "state.json"
state = json.loads(path.read_text()) if path.is_file() else {**kept, "done": {}}
if {k: state.get(k) for k in ("config", "capture")} != {k: kept[k] for k in ("config", "capture")}:
    sys.exit(f"{saved}/state.json is of another config or capture than {path}")
for run in ("animation-run", "renderer-run"):
    if (saved / run).is_dir() and not (work / run).is_dir():
        shutil.copytree(saved / run, work / run)
        print(f"restored the unfinished {run} from {saved}")
for stage, info in kept["done"].items():
    if stage not in state["done"]:
        shutil.rmtree(work / stage, ignore_errors=True)
        if stage == "dataset":  # only its head and parameters: face and renderer are done
            shutil.copytree(saved / "dataset-lite", work / stage)
        elif stage != "capture":
            shutil.copytree(saved / stage, work / stage)
        state["done"][stage] = info
        print(f"restored the {stage} stage from {saved}")
path.write_text(json.dumps(state, indent=1) + "\n")
PY
fi
[ -x .venv-landmarks/bin/python ] || make landmarks-env  # the detector's own environment
exec .venv/bin/avatar build "$CAPTURE" --out runs/default-rebuilt --config cpu --work "$WORK" \
  "${ARGS[@]}"
