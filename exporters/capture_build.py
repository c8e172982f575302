"""``avatar build CAPTURE --out avatars/NAME``: from a capture folder to a proven bundle.

Stages, in order (``STAGES``); each records itself in ``<work>/state.json`` when it finishes, so
a build that is interrupted resumes at the stage it was in (the trainers resume from their own
checkpoints, the fit from its per-take cache, the landmarks from theirs):

1. ``capture``: the folder is checked (``CaptureFolder``) and the detector runs on every camera
   of every take, where its cache is missing or stale;
2. ``dataset``: fit, visemes, textures and frames (``training.capture.dataset_stage``);
3. ``face``: the mouth and eye VAEs, then their artifacts and the per-frame face parameters;
4. ``speech``: the capture's speech takes, if it has any, fitted, cropped and encoded by the
   face model into more training takes for the animation model
   (``training.capture.speech_stage``);
5. ``animation``: priors, style encoder, animation net and 2D style VAE on the takes and the
   speech takes;
6. ``presets``: k-means clusters of the training windows, ``style-1`` ... (a real capture has
   no style labels), under the names ``--preset-name`` gives them (``exporters.build_presets``);
7. ``renderer``: I_orig of every frame and camera, then the neural renderer;
8. ``export``: every model to ONNX with parity checks, the bundle written, with the most frontal
   capture camera as the serving camera and its clean plate as the background;
9. ``proof``: the bundle loaded by the runtime and one sentence rendered (``prove_bundle``).

The work folder (default ``<out>.build``) keeps what the stages make; the bundle is the only
thing written to ``--out``. One build at a time holds a work folder (``hold_work``). Configs
(``BUILD_CONFIGS``): ``tiny`` for tests, ``cpu`` for an avatar on the 2-core machine
(docs/capture.md has its wall time).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from exporters.build_presets import build_presets, check_preset_names, cluster_names

STAGES = ("capture", "dataset", "face", "speech", "animation", "presets", "renderer", "export",
          "proof")
NEEDS = {"dataset": ("capture",), "face": ("dataset",), "speech": ("face",),
         "animation": ("speech",), "presets": ("animation",), "renderer": ("face",),
         "export": ("presets", "renderer"), "proof": ("export",)}  # fmt: skip
"""What each stage reads: a stage whose input changed is redone with everything that needs it
(more speech takes redo the animation, not the renderer; new preset names redo the presets,
the export and the proof)."""
STATE = "state.json"
LOCK = "build.lock"


@dataclass(frozen=True)
class BuildConfig:
    name: str
    size: int
    """Frame size of the dataset, the renderer and the bundle."""
    keyframe_every: int
    """Frames between the keyframes on which the texture views are chosen."""
    static_keyframes: int
    """Keyframes averaged into the static atlas."""
    face: str
    animation: str
    renderer_preset: str
    """The training presets of ``training/configs.py``."""
    presets: int
    """The most style presets (k-means clusters): k is chosen by the best silhouette
    (``style_presets.choose_k``), at most one per training window."""
    renderer: dict[str, Any] | None = None
    """Overrides of the renderer preset (the tiny preset's 2 steps learn no matte)."""


BUILD_CONFIGS = {
    "tiny": BuildConfig("tiny", 96, 10, 6, "tiny", "tiny", "tiny", 2,
                        renderer={"steps": 600, "batch": 4, "lr": 3e-3, "log_every": 200,
                                  "checkpoint_every": 200}),
    "cpu": BuildConfig("cpu", 256, 25, 24, "cpu", "cpu", "cpu", 6),
}


def needed(stage: str) -> set[str]:
    """``stage`` and every stage it needs, directly or not (``NEEDS``)."""
    want = {stage}
    for earlier in reversed(STAGES[: STAGES.index(stage)]):
        if any(earlier in NEEDS.get(s, ()) for s in want):
            want.add(earlier)
    return want


def dependents(stage: str) -> set[str]:
    """``stage`` and every stage that needs it, directly or not (``NEEDS``)."""
    gone = {stage}
    for later in STAGES[STAGES.index(stage) + 1:]:
        if gone & set(NEEDS.get(later, ())):
            gone.add(later)
    return gone


class _State:
    """``state.json``: the finished stages with their seconds, for this config."""

    def __init__(self, work: Path, config: BuildConfig, capture: Path) -> None:
        self.path = work / STATE
        doc = json.loads(self.path.read_text()) if self.path.is_file() else {}
        want = {"config": asdict(config), "capture": str(capture.resolve())}
        if doc and {k: doc.get(k) for k in want} != want:
            from avatar_runtime.errors import AvatarError

            raise AvatarError(f"{work} holds a build of another capture or config "
                              f"({doc.get('capture')}, {doc.get('config', {}).get('name')}); "
                              "pass another --work or delete it")  # fmt: skip
        self.doc = {**want, "done": doc.get("done", {})}

    def done(self, stage: str) -> bool:
        return stage in self.doc["done"]

    def redo(self, stage: str) -> None:
        """Forget ``stage`` and every stage that needs it (``NEEDS``): their inputs changed."""
        gone = dependents(stage)
        self.doc["done"] = {k: v for k, v in self.doc["done"].items() if k not in gone}

    def finish(self, stage: str, seconds: float, **info: Any) -> None:
        self.doc["done"][stage] = {"seconds": round(seconds, 1), **info}
        tmp = self.path.with_suffix(".partial")
        tmp.write_text(json.dumps(self.doc, indent=1) + "\n")
        tmp.replace(self.path)


def _bar(desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=1000, desc=desc, disable=not enabled, mininterval=2.0,
                bar_format="{desc}: {percentage:3.0f}% {elapsed} elapsed, ETA {remaining}")


def build_from_capture(capture: str | Path, out: str | Path, *, config: str = "tiny",
                       work: str | Path | None = None, name: str | None = None,
                       preset_names: dict[str, str] | None = None, target: str | None = None,
                       detector=None, progress: bool = True,
                       say: Callable[[str], None] = print) -> dict[str, Any]:  # fmt: skip
    """Run (or resume) every stage (module docstring); returns the state document.

    ``preset_names`` maps clusters to names (``{"style-3": "happy"}``, checked by
    ``build_presets.parse_preset_names``); None keeps the names an earlier run gave, unless the
    animation model is trained again, whose clusters are new. ``target`` runs only that stage
    and the stages it needs (``needed``), then stops: ``target="renderer"`` trains the renderer
    while the dataset it reads is on disk, before the speech and animation stages."""
    if config not in BUILD_CONFIGS:
        from avatar_runtime.errors import AvatarError

        raise AvatarError(f"unknown build config {config!r}; choose one of "
                          f"{', '.join(BUILD_CONFIGS)}")  # fmt: skip
    if target is not None and target not in STAGES:
        from avatar_runtime.errors import AvatarError

        raise AvatarError(f"unknown build stage {target!r}; choose one of {', '.join(STAGES)}")
    wanted = needed(target) if target is not None else set(STAGES)
    capture, out = Path(capture), Path(out)
    work = Path(work) if work is not None else out.with_name(out.name + ".build")
    work.mkdir(parents=True, exist_ok=True)
    with hold_work(work):
        return _build(capture, out, work, BUILD_CONFIGS[config], name, preset_names, target,
                      wanted, detector, progress, say)  # fmt: skip


@contextmanager
def hold_work(work: Path) -> Iterator[None]:
    """Hold ``work`` for one build: two builds writing one work folder would interleave their
    stages' files and ``state.json``, so a second is refused by name. The lock is the kernel's
    (``flock`` on ``<work>/build.lock``): it goes with the process, so a killed build leaves
    none behind; the file names the holder for the message."""
    import fcntl

    from avatar_runtime.errors import AvatarError

    with (work / LOCK).open("a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise AvatarError(f"{work} is in use by another build ({holder}); wait for it to "
                              "finish, or pass another --work") from None  # fmt: skip
        f.truncate(0)
        f.write(f"pid {os.getpid()}\n")
        f.flush()
        try:
            yield
        finally:
            f.truncate(0)


def _build(capture: Path, out: Path, work: Path, cfg: BuildConfig, name: str | None,
           preset_names: dict[str, str] | None, target: str | None, wanted: set[str], detector,
           progress: bool, say: Callable[[str], None]) -> dict[str, Any]:  # fmt: skip
    """``build_from_capture`` once the work folder is held."""
    from training.capture.face_mesh import MediaPipeDetector

    state = _State(work, cfg, capture)
    detector = detector or MediaPipeDetector()
    name = name or out.name
    found = state.doc["done"].get("presets", {})  # read before a redo forgets it
    named = found.get("names")
    if preset_names is not None and named is not None:  # refused before the state changes
        check_preset_names(cluster_names(found["presets"]), preset_names)
    spoken = state.doc["done"].get("speech", {}).get("fingerprint")
    if spoken is not None and spoken != speech_fingerprint(capture):
        say("the capture's speech takes (or how the speech stage calibrates them) changed: the "
            "speech stage and those that need it run again")
        state.redo("speech")
    for stage, why in outdated(state.doc["done"]).items():
        say(why)
        state.redo(stage)
    if preset_names is not None and named is not None and preset_names != named:
        say("the preset names changed: the presets, the export and the proof run again")
        state.redo("presets")
    names = preset_names if preset_names is not None else (named or {})

    steps = {"capture": lambda: _capture(capture, detector),
             "dataset": lambda: _dataset(capture, work, cfg, detector, progress),
             "face": lambda: _face(work, cfg, progress),
             "speech": lambda: _speech(capture, work, cfg, detector, progress),
             "animation": lambda: _animation(work, cfg, progress),
             "presets": lambda: build_presets(work, training_params(work), cfg.presets, names),
             "renderer": lambda: _renderer(work, cfg, progress),
             "export": lambda: _export(work, out, name, cfg),
             "proof": lambda: _proof(out)}
    for k, stage in enumerate(STAGES):
        if state.done(stage):
            say(f"[{k + 1}/{len(STAGES)}] {stage}: done earlier "
                f"({state.doc['done'][stage]['seconds']} s)")  # fmt: skip
            continue
        if stage not in wanted:
            say(f"[{k + 1}/{len(STAGES)}] {stage}: not run ({target} does not need it)")
            continue
        say(f"[{k + 1}/{len(STAGES)}] {stage} ...")
        if preset_names is None and names and stage != "presets" and "presets" in dependents(
                stage):  # the animation model trains again: its clusters are new
            say(f"the {stage} stage runs again, so the style clusters will be new: the names "
                f"given earlier ({', '.join(f'{c}={n}' for c, n in names.items())}) are dropped; "
                "watch the presets and name them again (--preset-name)")  # fmt: skip
            names = {}
        state.redo(stage)  # what a stage that runs again feeds runs again too
        t0 = time.perf_counter()
        info = steps[stage]() or {}
        state.finish(stage, time.perf_counter() - t0, **info)
        say(f"[{k + 1}/{len(STAGES)}] {stage}: {time.perf_counter() - t0:.0f} s"
            + "".join(f", {key} {value}" for key, value in info.items()))
    return state.doc


def outdated(done: dict[str, Any]) -> dict[str, str]:
    """The finished stages of ``done`` that an older build made in a way this one does not
    reuse, each with why: a renderer trained on render pairs older than ``PAIRS_FORMAT``
    (before the colour calibration or the plate's exposure), or one that shipped its run's
    last weights rather than its best validation's (``kept_step``; its run resumes finished,
    so only the choice is redone). ``scripts/rebuild_state.py`` applies the same rule to what
    it keeps."""
    from training.data.render_pairs import PAIRS_FORMAT

    rendered = done.get("renderer")
    if rendered is None:
        return {}
    if rendered.get("pairs") != PAIRS_FORMAT:
        return {"renderer": f"the render pairs' format changed ({rendered.get('pairs')} to "
                f"{PAIRS_FORMAT}: the plate at each frame's exposure now): the renderer stage "
                "and those that need it run again"}
    if "kept_step" not in rendered:
        return {"renderer": "the renderer stage ships its run's best validation weights now, "
                "not its last: it and the stages that need it run again"}
    return {}


def _capture(capture: Path, detector) -> dict[str, Any]:
    from training.capture.dataset_stage import check_capture
    from training.capture.format import CaptureFolder
    from training.capture.landmarks import cached_landmarks

    folder = CaptureFolder(capture)
    check_capture(folder)
    found = []
    for take in folder.takes.values():
        for cam, cal in folder.calibration.cameras.items():
            lm = cached_landmarks(take.root, cam, lambda t=take, c=cam: t.frames(c), detector,
                                  take.n_frames, tuple(cal.image_size))  # fmt: skip
            found.append(float(lm.found.mean()))
    return {"takes": len(folder.takes), "cameras": len(folder.cameras),
            "face_found": round(float(np.mean(found)), 4)}  # fmt: skip


def _dataset(capture: Path, work: Path, cfg: BuildConfig, detector, progress: bool):
    from training.capture.dataset_stage import capture_to_dataset

    out = work / "dataset"  # an interrupted stage resumes from its fits and finished takes
    bar = _bar("dataset", progress)

    def report(stage: str, frac: float) -> None:
        bar.set_description_str(f"dataset ({stage})")
        bar.n = int(1000 * frac)
        bar.refresh()

    try:
        manifest = capture_to_dataset(capture, out, work, size=cfg.size,
                                      keyframe_every=cfg.keyframe_every,
                                      static_keyframes=cfg.static_keyframes, detector=detector,
                                      config=asdict(cfg), resume=True,
                                      progress=report)  # fmt: skip
    finally:
        bar.close()
    fit = manifest["capture"]["fit_rms_px"]
    return {"frames": sum(t["n_frames"] for t in manifest["takes"]),
            "fit_rms_px": round(float(np.mean(list(fit.values()))), 3),
            "atlas_seen": manifest["capture"]["atlas_seen"]}  # fmt: skip


def _face(work: Path, cfg: BuildConfig, progress: bool):
    from training.configs import face_preset
    from training.data.dataset import CaptureDataset
    from training.face_artifacts import write_face_artifacts
    from training.train_face import train_face

    data = work / "dataset"
    results = train_face(data, work / "face-run", face_preset(cfg.face),
                         head=CaptureDataset(data).head()[0], progress=progress)  # fmt: skip
    write_face_artifacts(data, work / "face-run", work / "face")
    return {f"{r}_l1": round(m["l1"], 4) for r, m in results.items()}


def speech_fingerprint(capture: Path) -> str:
    """What the speech stage encoded: the capture's speech takes, their frames and cameras, and
    how it calibrates them (``speech_calibration.CALIBRATION``)."""
    import hashlib

    from training.capture.format import CaptureFolder
    from training.capture.speech_calibration import CALIBRATION

    takes = [[n, t.n_frames, t.cameras] for n, t in CaptureFolder(capture).speech.items()]
    return hashlib.sha256(json.dumps([CALIBRATION, takes]).encode()).hexdigest()[:16]


def _speech(capture: Path, work: Path, cfg: BuildConfig, detector, progress: bool):
    from training.capture.speech_stage import speech_params

    bar = _bar("speech", progress)

    def report(frac: float) -> None:
        bar.n = int(1000 * frac)
        bar.refresh()

    try:
        info = speech_params(capture, work, keyframe_every=cfg.keyframe_every, detector=detector,
                             progress=report)  # fmt: skip
    finally:
        bar.close()
    return {**info, "fingerprint": speech_fingerprint(capture)}


def training_params(work: Path):
    """The animation model's training parameters: the takes' (``face/params.npz``) and the
    speech takes' (``speech/params.npz``, where the capture has any). A missing
    ``speech/params.npz`` the finished speech stage wrote is refused, not skipped."""
    from training.face_params import load_params, merge_params

    params = load_params(work / "face" / "params.npz")
    speech = work / "speech" / "params.npz"
    if speech.is_file():
        return merge_params(params, load_params(speech))
    state = work / "state.json"
    done = json.loads(state.read_text())["done"] if state.is_file() else {}
    if done.get("speech", {}).get("takes", 0):  # the stage encoded some: they must be used
        from avatar_runtime.errors import AvatarError

        raise AvatarError(f"{speech} is missing, but the speech stage encoded "
                          f"{done['speech']['takes']} speech takes into it: rerun that stage "
                          f"(delete \"speech\" from {state}'s \"done\" and build again)")
    return params


def _animation(work: Path, cfg: BuildConfig, progress: bool):
    import torch

    from training.animation_artifacts import FP16_TOLERANCE, fp16_error
    from training.animation_infer import load_animation_models
    from training.checkpoints import save_checkpoint
    from training.configs import animation_preset
    from training.train_animation import train_animation

    params = training_params(work)
    run = work / "animation-run"
    # a run on other parameters (the speech takes changed) starts again
    stale = any(json.loads(f.read_text()).get("data_hash") not in (None, params.data_hash)
                for f in run.glob("*.json"))  # fmt: skip
    train_animation(params, run, animation_preset(cfg.animation), fresh=stale,
                    progress=progress)  # fmt: skip
    models, meta = load_animation_models(work / "animation-run")
    err = fp16_error(models, params)
    half = err <= FP16_TOLERANCE
    out = work / "animation"
    out.mkdir(parents=True, exist_ok=True)
    weights = {f"{n}.{key}": v for n, m in models.items() for key, v in m.state_dict().items()}
    save_checkpoint(out, "animation", weights, {
        **{key: meta[key] for key in ("model", "config", "data_hash", "steps") if key in meta},
        "models": list(models), "weights_dtype": "float16" if half else "float32",
        "fp16_max_error_std": err}, dtype=torch.float16 if half else None)  # fmt: skip
    return {"weights": "float16" if half else "float32"}


def _renderer(work: Path, cfg: BuildConfig, progress: bool):
    import torch

    from training.checkpoints import save_checkpoint
    from training.configs import renderer_preset
    from training.data.dataset import sha256_file
    from training.data.render_pairs import PAIRS_FORMAT, build_render_pairs
    from training.renderer_artifacts import FP16_TOLERANCE, fp16_error
    from training.train_renderer import BEST, load_renderer, train_renderer

    data, pairs = work / "dataset", work / "pairs"
    made = pairs / "pairs.json"
    doc = json.loads(made.read_text()) if made.is_file() else {}
    # pairs of an older format or other face parameters are drawn again, and the run on them
    # starts again; missing pairs are drawn (the same bytes) and an unfinished run resumes
    fresh = doc != {} and (doc.get("format") != PAIRS_FORMAT or doc.get("face_params_sha256")
                           != sha256_file(work / "face" / "params.npz"))
    if fresh or not doc:
        shutil.rmtree(pairs, ignore_errors=True)
        build_render_pairs(data, work / "face", pairs, heldout=False, progress=progress)
    last = train_renderer(data, pairs, work / "renderer-run",
                          renderer_preset(cfg.renderer_preset, **(cfg.renderer or {})),
                          fresh=fresh, progress=progress)  # fmt: skip
    model, meta = load_renderer(work / "renderer-run", BEST)
    metrics = meta["metrics"]
    probe = np.load(next(pairs.glob("*/iorig_*.npy")), mmap_mode="r")[:8]
    err16 = fp16_error(model, np.asarray(probe))
    dtype = torch.float16 if err16 <= FP16_TOLERANCE else None
    keep = {k: v for k, v in meta.items() if k not in ("history", "val_history")}
    keep["weights_dtype"] = "float16" if dtype else "float32"
    save_checkpoint(work / "renderer", "renderer",
                    {f"net.{k}": v for k, v in model.state_dict().items()}, keep, dtype=dtype)
    return {"psnr": round(metrics["psnr"], 2), "matte_iou": round(metrics["iou"], 4),
            "pairs": PAIRS_FORMAT, "kept_step": meta["step"],
            "last": {"step": meta["config"]["steps"], "psnr": round(last["psnr"], 2),
                     "matte_iou": round(last["iou"], 4)}}  # fmt: skip


def _export(work: Path, out: Path, name: str, cfg: BuildConfig):
    from exporters.bundle import load_sources, write_bundle
    from training.data.colour_gains import frontal_camera
    from training.data.dataset import CaptureDataset
    from training.motion_bank import longest_window

    ds = CaptureDataset(work / "dataset")
    cam = frontal_camera(ds)  # the renderer's colours are this camera's too
    plate = work / "dataset" / "backgrounds" / f"{cam}.png"
    src = load_sources(work / "face", work / "animation", work / "renderer", size=cfg.size,
                       background=plate, renderer_light=None, head=ds.head(),
                       camera=ds.cameras[cam],
                       presets=work / "presets" / "presets.json")  # fmt: skip
    report = write_bundle(replace(src, bank_window=longest_window(src.animation, src.params)),
                          out, name=name)
    return {"camera": cam, "megabytes": round(report["bytes"] / 1e6, 1)}


def _proof(out: Path):
    from exporters.bundle import prove_bundle

    proof = prove_bundle(out)
    return {"frames": proof["frames"], "expected": proof["expected"]}
