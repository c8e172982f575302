"""The speech stage of ``avatar build``: a capture's speech takes become more training takes for
the animation model.

The takes of a capture train every model, and a shoot of 260 s (the cpu shoot, the paper's
6500 frames) is too little speech for the animation net: it learns the script by heart, and
its lip error on held-out frames stays near the viseme lookup's (docs/animation.md: 0.81 of
lookup on 260 s, 0.41 with 51 min more). More speech is cheap to film (one webcam will do) and
needs none of what makes a take expensive, so a capture may hold speech takes
(``format.SPEECH_DIR``), and the face model, once trained on the takes, turns them into
parameters as it does the takes' (``face_params.encode_frames``). Per speech take:

1. **Landmarks** of each camera that filmed it (cached beside the footage) and the **fit** of
   pose and b with the actor's shape held, the shape the dataset stage fitted on the first take;
   cached per take in ``<work>/speech-fit``;
2. **Visemes** from the audio and transcript through the speech aligner;
3. **Crops** of the mouth and eyes from those cameras, over the dataset's static atlas where
   they see nothing (``dataset_stage.Crops``, the takes' extraction), with the footage's colours
   first matched to the takes' through the camera's clean plate (``takes_gain``): a speech take
   is another session, with another exposure and white balance;
4. **Parameters**: both encoders' means with b, and the pose, (T, 518);
5. **Calibration** onto the takes' encoding (``speech_calibration``): every take is encoded
   again the same way from the speech takes' cameras alone (its mirror), and a ridge map from
   the mirrors to the takes' parameters is applied to the speech takes'.

Each take's parameters go to ``<work>/speech/<take>.npz`` with a key of what made them (the
capture, the take, the face model's weights, the shape, the keyframe spacing): an interrupted
stage resumes after its last whole take, and a retrained face model redoes them all.
The mirrors go to ``<work>/speech/mirror/`` the same way. ``<work>/speech/params.npz`` holds
every speech take, calibrated, in the ``face_params`` format without validation frames, which
the animation stage adds to the takes' parameters (``merge_params``).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from avatar_runtime.errors import AvatarError
from training.capture.dataset_stage import (
    SCHEME,
    Crops,
    fit_capture_take,
    load_fit,
    reference_view,
    take_visemes,
    views_at,
)
from training.capture.format import CaptureError, CaptureFolder, CaptureTake
from training.capture.landmarks import Detector
from training.capture.speech_calibration import CALIBRATION, fit_calibration, mirror_name
from training.capture.texture import TextureExtractor

PARAMS = "params.npz"
COLOUR = "plate-median-1"
"""How a speech take's colours are matched to the takes' (``plate_gains``); in the key."""
GAIN_EVERY = 25
"""Frames between the colour-gain measurements (interpolated between)."""


def _key(capture: Path, take: CaptureTake, face: bytes, shape: np.ndarray, every: int) -> str:
    h = hashlib.sha256(json.dumps([str(capture.resolve()), take.name, take.n_frames, take.cameras,
                                   SCHEME, every, COLOUR]).encode())  # fmt: skip
    h.update(face)
    h.update(np.ascontiguousarray(shape, np.float64).tobytes())
    return h.hexdigest()


def plate_gains(frames: np.ndarray, plate: np.ndarray) -> np.ndarray:
    """(T, 3) gains per frame and channel that bring a camera's footage to the exposure and
    white balance of its clean plate: the median ratio of plate to frame over the background
    (away from the actor, neither black nor clipped), measured every ``GAIN_EVERY`` frames
    and interpolated between."""
    from scipy import ndimage

    from training.capture.dataset_stage import estimate_masks

    at = np.unique(np.r_[np.arange(0, len(frames), GAIN_EVERY), len(frames) - 1])
    gains = np.ones((len(at), 3))
    for k, i in enumerate(at):
        f = frames[i].astype(np.float32)
        actor = ndimage.binary_dilation(estimate_masks(frames[i : i + 1], plate)[0], iterations=4)
        bg = ~actor & (f.min(axis=-1) > 8) & (f.max(axis=-1) < 247)
        if bg.sum() >= 100:
            gains[k] = np.median(plate[bg].astype(np.float32) / np.maximum(f[bg], 1.0), axis=0)
    return np.stack([np.interp(np.arange(len(frames)), at, gains[:, c]) for c in range(3)], -1)


def takes_gain(folder: CaptureFolder, camera: str) -> np.ndarray:
    """(3,) the mean ``plate_gains`` of a camera over the takes: a speech take is another
    session (another exposure and white balance: 10 % apart in the synthetic shoot), and the
    face model learnt the takes' colours, so a speech take is brought to the plate and then to
    the takes' mean exposure, ``plate_gains / takes_gain``."""
    plate = folder.background(camera)
    if plate is None:
        raise CaptureError(f"{folder.root}/backgrounds/{camera}.png is missing: the speech stage "
                           "matches the speech takes' colours to the takes' by the camera's "
                           "clean plate", folder.root / "backgrounds" / f"{camera}.png")
    return np.mean([plate_gains(t.frames(camera), plate).mean(axis=0)
                    for t in folder.takes.values()], axis=0)  # fmt: skip


def source_take(folder: CaptureFolder, name: str) -> CaptureTake:
    """Speech take ``name``, or for a mirror (``take1@cam1``) the take seen by those cameras
    alone."""
    if "@" not in name:
        return folder.speech[name]
    take, cameras = name.split("@")
    whole = folder.takes[take]
    return replace(whole, name=name, videos={c: whole.videos[c] for c in cameras.split("+")})


def _out(work: Path, name: str) -> Path:
    return work / "speech" / ("mirror" if "@" in name else "") / f"{name}.npz"


def held_shape(folder: CaptureFolder, work: Path) -> np.ndarray:
    """The actor's shape as the dataset stage fitted it on the first take (its fit cache)."""
    first = next(iter(folder.takes))
    path = work / "fit" / f"{first}.npz"
    if not path.is_file():
        raise CaptureError(f"{path} is missing: the speech stage holds the shape the dataset "
                           "stage fitted; run the dataset stage first", path)  # fmt: skip
    return load_fit(path).shape


def speech_params(capture: str | Path, work: str | Path, *, keyframe_every: int,
                  detector: Detector | None, workers: int | None = None,
                  progress: Callable[[float], None] | None = None) -> dict[str, Any]:  # fmt: skip
    """Write ``<work>/speech/params.npz`` from the capture's speech takes (module docstring),
    with the dataset (``<work>/dataset``) and face model (``<work>/face``) of the same build;
    returns what it did. A capture without speech takes writes nothing. With no ``detector``
    it only merges the encodings already there (``scripts/rebuild_state.py`` remakes the file
    from kept encodings) and raises ``AvatarError`` where one is missing or of another key.

    ``workers`` (default: the CPU count) encode that many takes at once, each in its own
    process: the fit and the crops are single-threaded numpy, so one process keeps one core
    busy."""
    import os

    from training.face_params import write_extra_params

    capture, work = Path(capture), Path(work)
    folder = CaptureFolder(capture)
    out = work / "speech"
    (out / PARAMS).unlink(missing_ok=True)
    if not folder.speech:
        return {"takes": 0, "frames": 0}
    shape = held_shape(folder, work)
    face = b"".join((work / "face" / f"{r}.safetensors").read_bytes() for r in ("mouth", "eyes"))
    sets = sorted({tuple(t.cameras) for t in folder.speech.values()})
    takes = {n: source_take(folder, n) for n in
             [*folder.speech, *(mirror_name(t, c) for c in sets for t in folder.takes)]}
    keys = {n: _key(capture, t, face, shape, keyframe_every) for n, t in takes.items()}
    todo = [n for n, k in keys.items() if _cached(_out(work, n)) != k]
    if todo and detector is None:
        raise AvatarError(f"{len(todo)} of the {len(keys)} speech takes and mirrors have no "
                          f"encoding in {out} of this capture, face model and shape "
                          f"({', '.join(todo[:3])}{', ...' if len(todo) > 3 else ''}): "
                          "they need the speech stage")  # fmt: skip
    total = sum(takes[n].n_frames for n in todo)
    report = progress or (lambda frac: None)
    (out / "mirror").mkdir(parents=True, exist_ok=True)
    cameras = sorted({c for n in todo for c in takes[n].cameras})
    job = (capture, work, keyframe_every, detector, {c: takes_gain(folder, c) for c in cameras})
    workers = min(len(todo), workers or os.cpu_count() or 1)
    done = 0
    if workers <= 1:
        for name in todo:
            at = done
            encode_speech_take(*job, name, keys[name],
                               lambda i, at=at: report((at + i) / total))  # fmt: skip
            done += takes[name].n_frames
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # spawned, not forked: the build's process has torch's thread pools running
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_worker) as pool:  # fmt: skip
            futures = {pool.submit(encode_speech_take, *job, n, keys[n]): n for n in todo}
            for f in as_completed(futures):
                f.result()
                done += takes[futures[f]].n_frames
                report(done / total)
    got = {}
    for name in takes:
        with np.load(_out(work, name)) as z:
            if str(z["key"]) != keys[name]:
                raise AvatarError(f"{_out(work, name)} changed while the stage ran: another "
                                  "process writes this work folder; stop it and build again")
            got[name] = {k: z[k] for k in ("x", "visemes", "rms_px")}
    calibrations = {cams: calibrate(work, {t: got[mirror_name(t, cams)]["x"]
                                           for t in folder.takes}) for cams in sets}
    xs = {n: calibrations[tuple(t.cameras)].apply(got[n]["x"].astype(np.float32))
          for n, t in folder.speech.items()}  # fmt: skip
    visemes = {n: got[n]["visemes"] for n in folder.speech}
    digest = hashlib.sha256("".join([*keys.values(), CALIBRATION]).encode()).hexdigest()
    write_extra_params(out / PARAMS, xs, visemes, int(round(folder.fps)), digest)
    return {"takes": len(xs), "frames": sum(len(x) for x in xs.values()),
            "fit_rms_px": round(float(np.mean([float(got[n]["rms_px"])
                                               for n in folder.speech])), 3),
            "calibration": {"+".join(c): {"lambdas": k.lambdas, "held_out_rmse_std": k.held_out}
                            for c, k in calibrations.items()}}  # fmt: skip


def calibrate(work: Path, mirrors: dict[str, np.ndarray]):
    """The ``speech_calibration`` map from the takes' mirrors (take -> (T, 518)) to their
    multi-view parameters (``<work>/face/params.npz``), the validation frames left out."""
    from training.face_params import load_params

    params = load_params(work / "face" / "params.npz")
    val_take, val_n = params.validation
    pairs = []
    for take, single in mirrors.items():
        multi = params.x[take]
        if len(multi) != len(single):
            raise CaptureError(f"{take}: {len(single)} frames in the capture, {len(multi)} in "
                               "the dataset the face stage encoded; the capture changed since: "
                               "build it in a fresh --work")  # fmt: skip
        skip = val_n if take == val_take else 0
        pairs.append((single[skip:].astype(np.float32), multi[skip:].astype(np.float32)))
    return fit_calibration(pairs)


def _cached(path: Path) -> str | None:
    """The key of an encoded speech take, or None."""
    if not path.is_file():
        return None
    with np.load(path) as z:
        return str(z["key"])


def _worker() -> None:
    """A worker's setup: one torch thread (the pool has a process per core), and on Linux it is
    killed with the build's process, which it would otherwise outlive."""
    import signal

    import torch

    torch.set_num_threads(1)
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


_CONTEXT: dict[str, Any] = {}


def _context(work: Path) -> dict[str, Any]:
    """The build's head, texel map and face model, loaded once per process (again where the
    files changed)."""
    from training.data.dataset import CaptureDataset
    from training.head.build import build_head
    from training.train_face import load_face_model

    files = [work / "dataset" / "head" / "mesh.npz",
             *(work / "face" / f"{r}.safetensors" for r in ("mouth", "eyes"))]  # fmt: skip
    key = [(str(f), f.stat().st_mtime_ns) for f in files]
    if _CONTEXT.get("key") != key:
        head, atlas = CaptureDataset(work / "dataset").head()
        _CONTEXT.clear()
        _CONTEXT.update(
            key=key, atlas=atlas, ex=TextureExtractor(head), template=build_head()[0],
            rects={r: getattr(head, f"{r}_rect").pixels(*head.atlas_size)
                   for r in ("mouth", "eyes")},
            models={r: load_face_model(work / "face", r)[0] for r in ("mouth", "eyes")})
    return _CONTEXT


def encode_speech_take(capture: Path, work: Path, every: int, detector: Detector,
                       targets: dict[str, np.ndarray], name: str, key: str,
                       report: Callable[[int], Any] | None = None) -> None:  # fmt: skip
    """Fit, crop and encode speech take ``name`` into ``<work>/speech/<name>.npz`` (written
    whole or not at all) with its ``key``."""
    from training.face_params import encode_frames

    ctx = _context(work)
    ex, rects = ctx["ex"], ctx["rects"]
    folder = CaptureFolder(capture)
    shape = held_shape(folder, work)
    take = source_take(folder, name)
    frames = {c: take.frames(c) for c in take.cameras}
    cache = work / "speech-fit" / f"{name}.npz"
    if cache.is_file() and not np.allclose(load_fit(cache).shape, shape):
        cache.unlink()  # fitted with another shape: the dataset stage ran again
    fit = fit_capture_take(folder, take, frames, detector, ctx["template"], shape, cache)
    for c in take.cameras:  # the crops read colours matched to the takes' (takes_gain)
        gains = plate_gains(frames[c], folder.background(c)) / targets[c]
        for i, g in enumerate(gains.astype(np.float32)):
            frames[c][i] = np.clip(frames[c][i] * g + 0.5, 0, 255)
    # a mirror's visemes are the take's, which the dataset stage aligned
    vis = np.zeros(0, np.int64) if "@" in name else take_visemes(take, take.n_frames, folder.fps)[0]
    n = take.n_frames
    crops = Crops(ex, rects, every, reference_view(ex, fit, views_at(folder, frames, 0), 0))
    tex = {r: np.empty((n, h, w, 3), np.uint8) for r, (_, _, w, h) in rects.items()}
    for i in range(n):
        got = crops.frame(fit, lambda j: views_at(folder, frames, j), i, n, ctx["atlas"])
        for r in tex:
            tex[r][i] = got[r]
        if report is not None:
            report(i + 1)
    x = encode_frames(ctx["models"], tex["mouth"], tex["eyes"], fit.b, fit.pose)
    path = _out(work, name)
    np.savez(path.with_suffix(".partial.npz"), x=x.astype(np.float16), visemes=vis, key=key,
             rms_px=float(np.nanmean(fit.rms_px)))  # fmt: skip
    path.with_suffix(".partial.npz").replace(path)
