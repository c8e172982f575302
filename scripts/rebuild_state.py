"""What ``scripts/rebuild_default.sh`` keeps of the default's rebuild between machines, and how it
is put back (docs/realism.md, "The rebuild").

    python scripts/rebuild_state.py save WORK SAVED     # WORK -> SAVED (builds/default)
    python scripts/rebuild_state.py restore WORK SAVED  # SAVED -> WORK; exit 3: dataset first

``save`` keeps the finished stages small enough to commit (``KEPT``) with their ``state.json``
entries, an unfinished trainer's last checkpoint, and, once the face and renderer stages are
kept (nothing later reads a frame), the dataset's head, cameras, plates and per-take parameters
(``dataset-lite/``), and the per-take fits and the speech takes' encodings (``PER_TAKE``: the
speech stage reuses an encoding whose key still matches), which ``restore`` puts back where the
work folder lacks them.

``restore`` puts back a kept stage only once the stages it needs are done (``needed``): a stage
that runs again makes ``avatar build`` forget every stage that needs it, so a face model put
back before the dataset stage ran would be trained again. A kept face or renderer is put back
only if the dataset it was trained on has the content hash of the work folder's dataset (the
shoot and the dataset stage are deterministic: a fresh machine makes the same bytes), and a
kept renderer only if today's build would reuse it (``capture_build.outdated``: render pairs
of today's format, its best validation's weights; otherwise it trains again, and the dataset's
frames are made again for it). The speech stage's ``params.npz`` (36 MB for the default) is not
kept: ``restore`` merges the put-back encodings into it again (``speech_params`` with no
detector: no take is fitted) and puts the stage back only if the result has the kept data hash,
which names every encoding's key and the calibration. A kept stage that is not put back runs
again, and so does every kept stage that needs it. It exits 3 when the dataset stage has to run
first; run it again after that. It refuses a work folder that a build holds
(``capture_build.hold_work``); ``save`` only reads it, and runs beside the build.
"""

from __future__ import annotations

import filecmp
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from avatar_runtime.errors import AvatarError  # noqa: E402
from exporters.capture_build import STAGES, hold_work, needed, outdated  # noqa: E402

KEPT = ("face", "speech", "animation", "presets", "renderer")
"""Stages whose outputs are small enough to commit (the speech stage's: its parameters' data
hash, ``SPEECH_HASH``; ``restore`` merges the kept encodings into them again)."""
SPEECH_HASH = "speech/data_hash.json"
RUNS = ("animation", "renderer")
"""Trainers whose unfinished run (``<stage>-run/``) is kept, to resume."""
LITE = ("dataset.json", "cameras.json", "backgrounds", "head", "textures")
DATA_HASHED = {"face": "params.npz", "renderer": "renderer.json"}
"""The kept stages made from the dataset, and the file that names its content hash (the face
stage's: the hash its parameters were encoded from, ``_reencode_face``)."""
PER_TAKE = {"fit": "fit", "speech-fit": "speech-fit", "speech": "speech-encoded",
            "speech/mirror": "speech-encoded/mirror"}
"""Work folder -> kept folder of the per-take ``*.npz`` (not the speech stage's merged
``params.npz``, nor a ``*.partial.npz`` being written)."""
REENCODED_RMS_SD = 0.05
"""How far the kept face model's encoding of a dataset made again may sit from the kept one for
the face to be put back: the RMS over every frame and latent of a part (z_mouth, z_eyes, the
pose; the worst part), in units of each latent's sd over the kept encoding. A shoot and dataset
stage made again on another CPU kind do not give the same bytes (llvmpipe's and the BLAS's code
differ per instruction set): on an AMD EPYC with AVX-512 (2026-12-25) the dataset of the kept
fits, whose face was trained on an AVX2-only EPYC, re-encoded 0.020 sd RMS off for z_mouth and
0.016 for z_eyes (0.52 sd at worst), the pose exactly."""
REENCODED_FILE = "face/reencoded.json"


def _copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    (shutil.copytree if src.is_dir() else shutil.copy2)(src, dst)


def _current(done: dict) -> dict:
    """``done`` without the stages the build makes again (``outdated``): ``avatar build``
    forgets them only once it runs, so a work folder's ``state.json`` still lists an outdated
    renderer while the new run trains."""
    gone = outdated(done)
    return {k: v for k, v in done.items() if k not in gone}


def _per_take(src: Path, dst: Path, *, replace: bool) -> None:
    """Copy ``src``'s per-take ``*.npz`` into ``dst``: those that differ (``replace``), or
    those ``dst`` lacks."""
    dst.mkdir(parents=True, exist_ok=True)
    for f in sorted(src.glob("*.npz")):
        if f.name == "params.npz" or f.name.endswith(".partial.npz"):
            continue
        there = dst / f.name
        if not there.exists() or (replace and not filecmp.cmp(f, there, shallow=False)):
            shutil.copy2(f, there)


def save(work: Path, saved: Path) -> None:
    for mine, kept in PER_TAKE.items():
        _per_take(work / mine, saved / kept, replace=True)
    state = json.loads((work / "state.json").read_text())
    done = {k: v for k, v in _current(state["done"]).items() if k in KEPT}
    for stage in KEPT:
        shutil.rmtree(saved / stage, ignore_errors=True)
    for stage in done:
        if stage == "speech":  # its per-take encodings are kept apart (speech-encoded/)
            (saved / SPEECH_HASH).parent.mkdir(parents=True)
            (saved / SPEECH_HASH).write_text(json.dumps(_speech_hash(work)) + "\n")
        else:
            _copy(work / stage, saved / stage)
    said = list(done)
    for stage in RUNS:
        run = f"{stage}-run"
        shutil.rmtree(saved / run, ignore_errors=True)
        if stage not in done and (work / run).is_dir():
            _copy(work / run, saved / run)
            said.append(f"{run} (unfinished)")
    shutil.rmtree(saved / "dataset-lite", ignore_errors=True)
    if {"face", "renderer"} <= done.keys():
        data = work / "dataset"
        takes = [f"takes/{t.name}/{f}" for t in sorted((data / "takes").iterdir())
                 for f in ("params.npz", "phonemes.json")]  # fmt: skip
        for rel in [*LITE, *takes]:
            _copy(data / rel, saved / "dataset-lite" / rel)
        done = {"capture": state["done"]["capture"],
                "dataset": {**state["done"]["dataset"], "lite": True}, **done}
        said.append("dataset-lite")
    (saved / "state.json").write_text(json.dumps({**state, "done": done}, indent=1) + "\n")
    print("saved:", ", ".join(said))


def _data_hash(work: Path) -> str:
    from training.data.dataset import CaptureDataset

    return CaptureDataset(work / "dataset").content_hash


def _speech_hash(work: Path) -> str | None:
    """The data hash of the speech stage's ``params.npz`` (None where it wrote none: a capture
    without speech takes)."""
    import numpy as np

    path = work / "speech" / "params.npz"
    if not path.is_file():
        return None
    with np.load(path) as z:
        return str(z["data_hash"])


def _remake_speech(work: Path, saved: Path, kept: dict) -> str | None:
    """Merge the work folder's speech encodings into ``speech/params.npz`` as the speech stage
    does, and check its data hash against the kept one (what the kept animation stage was
    trained on); returns why not, or None."""
    from training.capture.speech_stage import speech_params

    want = json.loads((saved / SPEECH_HASH).read_text())
    try:
        speech_params(kept["capture"], work, keyframe_every=kept["config"]["keyframe_every"],
                      detector=None)  # fmt: skip
    except AvatarError as exc:
        return str(exc)
    got = _speech_hash(work)
    if got != want:
        (work / "speech" / "params.npz").unlink(missing_ok=True)
        return f"its encodings merge into other parameters ({got}, kept: {want})"
    return None


def _made_from(path: Path) -> str:
    """The dataset hash that ``path`` (a stage's meta or parameters) names."""
    if path.suffix == ".npz":
        import numpy as np

        with np.load(path) as z:
            return str(z["data_hash"])
    return json.loads(path.read_text())["data_hash"]


def _reencode_face(work: Path, saved: Path) -> str | None:
    """Put the kept face stage back for a work dataset of other bytes (``REENCODED_RMS_SD``):
    encode the work dataset with the kept face model, and keep that encoding as the stage's
    ``params.npz`` if it is within the tolerance of the kept one; returns why not, or None. The
    models' meta keeps the hash they were trained on; ``face/reencoded.json`` names it, the one
    the kept parameters were encoded from, the work dataset's, and the figures."""
    import numpy as np

    from avatar_runtime.session.capacity import cpu_model
    from training.data.dataset import CaptureDataset
    from training.face_params import POSE, Z_EYES, Z_MOUTH, encode_takes, load_params, write_params
    from training.step_loop import cpu_flags
    from training.train_face import load_face_model

    ds = CaptureDataset(work / "dataset")
    old = load_params(saved / "face" / "params.npz")
    if set(old.x) != {t.name for t in ds.takes()} or old.validation != tuple(
            ds.manifest["validation"]):  # fmt: skip
        return "its parameters are of other takes than the dataset's"
    models = {r: load_face_model(saved / "face", r)[0] for r in ("mouth", "eyes")}
    x = encode_takes(ds, models)
    if any(x[t].shape != old.x[t].shape for t in x):
        return "its parameters are of other frame counts than the dataset's"
    was = np.concatenate([old.x[t] for t in x])
    now = np.concatenate([x[t].astype(np.float16).astype(np.float32) for t in x])
    z = (now - was) / np.maximum(was.std(0), 1e-3)
    rms = max(float(np.sqrt(np.mean(z[:, part] ** 2))) for part in (Z_MOUTH, Z_EYES, POSE))
    worst = float(np.abs(z).max())
    if not rms <= REENCODED_RMS_SD:
        return (f"it was trained on another dataset, and re-encodes this one {rms:.3f} sd RMS off "
                f"its parameters (at most {REENCODED_RMS_SD})")
    shutil.rmtree(work / "face", ignore_errors=True)
    _copy(saved / "face", work / "face")
    write_params(work / "face" / "params.npz", ds, x)
    (work / REENCODED_FILE).write_text(json.dumps({
        "trained_on": json.loads((saved / "face" / "mouth.json").read_text())["data_hash"],
        "kept_encoded_from": old.data_hash, "encoded_from": ds.content_hash,
        "rms_sd": round(rms, 4), "max_sd": round(worst, 4), "tolerance_rms_sd": REENCODED_RMS_SD,
        "machine": f"{cpu_model()} ({'' if 'avx512f' in cpu_flags() else 'no '}AVX-512)",
    }, indent=1) + "\n")
    print(f"restored the face stage from {saved}, re-encoded: the dataset made again has other "
          f"bytes than the one its parameters were encoded from ({old.data_hash[:12]}...), and "
          f"its encoding sits {rms:.3f} sd RMS (its worst part; {worst:.2f} at worst) off the "
          "kept one")
    return None


def _rehash_renderer_run(work: Path, saved: Path) -> None:
    """Let the put-back unfinished renderer run resume on a work dataset of other bytes that
    the kept face re-encoded (``_reencode_face``): the run trained on the dataset the kept
    face's parameters were encoded from, and the work dataset encodes within the tolerance of
    those. Its checkpoints' meta then names the work dataset (``resumed_on`` the one it
    trained on), which ``step_loop.check_resume`` compares."""
    run, note = work / "renderer-run", work / REENCODED_FILE
    ours = _data_hash(work)
    if not note.is_file() or json.loads(note.read_text())["encoded_from"] != ours:
        return
    for name in ("last", "best"):
        path = run / f"{name}.json"
        if not path.is_file():
            continue
        meta = json.loads(path.read_text())
        if meta.get("data_hash") in (None, ours):
            continue
        if meta["data_hash"] != _made_from(saved / "face" / "params.npz"):
            print(f"the unfinished {run.name}'s {name} checkpoint was trained on another dataset "
                  "than the kept face's parameters: it does not resume")
            continue
        path.write_text(json.dumps({**meta, "data_hash": ours,
                                    "resumed_on": [*meta.get("resumed_on", []),
                                                   meta["data_hash"]]}, indent=1))  # fmt: skip
        print(f"the unfinished {run.name}'s {name} checkpoint resumes on the re-encoded dataset")


def restore(work: Path, saved: Path) -> int:
    """Put ``saved`` back into ``work`` (module docstring), holding it as a build does: not
    while a build runs on it."""
    work.mkdir(parents=True, exist_ok=True)
    with hold_work(work):
        return _restore(work, saved)


def _restore(work: Path, saved: Path) -> int:
    kept = json.loads((saved / "state.json").read_text())
    for mine, kept_in in PER_TAKE.items():
        _per_take(saved / kept_in, work / mine, replace=False)
    path = work / "state.json"
    state = json.loads(path.read_text()) if path.is_file() else {**kept, "done": {}}
    if {k: state.get(k) for k in ("config", "capture")} != {k: kept[k] for k in ("config",
                                                                                "capture")}:
        sys.exit(f"{saved}/state.json is of another config or capture than {path}")
    done = state["done"]
    for why in outdated(kept["done"]).values():
        print(f"not putting back the kept renderer, as {why} (on the dataset's frames)")
    if outdated(kept["done"]):
        # nor the dataset's head and parameters: the frames are needed again
        kept["done"] = {k: v for k, v in kept["done"].items()
                        if k not in ("renderer", "capture", "dataset")}  # fmt: skip
    for stage in RUNS:
        run = f"{stage}-run"
        if (saved / run).is_dir() and not (work / run).is_dir():
            _copy(saved / run, work / run)
            print(f"restored the unfinished {run} from {saved}")
    if "dataset" not in done and kept["done"].get("dataset", {}).get("lite"):
        shutil.rmtree(work / "dataset", ignore_errors=True)
        _copy(saved / "dataset-lite", work / "dataset")
        done.update(capture=kept["done"]["capture"], dataset=kept["done"]["dataset"])
        print(f"restored the dataset's head, cameras, plates and parameters from {saved}")
    waiting, again = [], set()  # again: kept stages that are not put back, and run again
    for stage in (s for s in STAGES if s in kept["done"] and s not in done):
        if needed(stage) & again:
            print(f"the kept {stage} stage needs {', '.join(sorted(needed(stage) & again))}, "
                  "which runs again: so does it")
            again.add(stage)
            continue
        if not needed(stage) - {stage} <= done.keys():
            waiting.append(stage)
            continue
        meta = DATA_HASHED.get(stage)
        if meta is not None and _made_from(saved / stage / meta) != _data_hash(work):
            why = (_reencode_face(work, saved) if stage == "face"
                   else "it was trained on another dataset")  # fmt: skip
            if why:
                print(f"the kept {stage} stage is not put back, as {why}: it runs again")
                again.add(stage)
                continue
            done[stage] = kept["done"][stage]
            continue
        if stage == "speech":  # from the per-take encodings put back above
            why = _remake_speech(work, saved, kept)
            if why:
                print(f"the kept speech stage is not put back, as {why}: it runs again")
                again.add(stage)
                continue
        else:
            shutil.rmtree(work / stage, ignore_errors=True)
            _copy(saved / stage, work / stage)
        done[stage] = kept["done"][stage]
        print(f"restored the {stage} stage from {saved}")
    if "face" in done and not waiting:
        _rehash_renderer_run(work, saved)
    path.write_text(json.dumps(state, indent=1) + "\n")
    if waiting:
        print(f"kept but not yet restored: {', '.join(waiting)} (the dataset stage runs first)")
        return 3
    return 0


if __name__ == "__main__":
    command, work, saved = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
    try:
        sys.exit(save(work, saved) if command == "save" else restore(work, saved))
    except AvatarError as exc:
        sys.exit(f"rebuild_state: {exc}")
