"""The capture stage of ``avatar build``: a capture folder becomes a capture dataset.

Per take, in order (``docs/capture.md``):

1. **Landmarks** of every camera from the detector, cached beside the footage
   (``landmarks.cached_landmarks``), mapped to head vertices (``correspondence``), with the
   detector's bias model (``bias``).
2. **Fit** (``fit.fit_take``) of pose and b per frame; the first take also fits the actor's
   shape, which the later takes hold fixed. Cached per take in the work folder, so an
   interrupted build resumes after the last fitted take.
3. **Visemes** from the take's audio and transcript through the speech aligner
   (``avatar_runtime.speech.aligner``), never from a synthetic actor's truth.
4. **Textures** (``texture.py``): the view of every triangle chosen on keyframes, one every
   ``keyframe_every`` frames; each frame's mouth and eye crops; the static atlas from the
   keyframes of every take. A killed stage resumes after the last take it wrote whole.
5. **Frames** for training: each camera's centre square, resized to ``size`` (its calibration
   moved and scaled with it), and a foreground mask by difference from the camera's clean plate
   (``MASK_LEVEL``; the largest region, holes filled): the dataset's masks are *estimated*, which
   the manifest records, as a real capture has no others.

The dataset (``training.data.dataset``) carries the fitted head: ``head/mesh.npz`` (the template
deformed to the fitted proportions, ``fit.identity_of``, with the shared blendshapes) and
``textures/atlas.png`` (the extracted atlas, with the template's alpha). ``w`` is empty (a real
actor has no expression weights) and ``gaze`` is zero (the eye texture carries the gaze).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from avatar_runtime.render.camera import PinholeCamera
from training.capture.bias import load_bias
from training.capture.correspondence import load_correspondence
from training.capture.fit import FitResult, fit_take, identity_of, undistort_points
from training.capture.format import CaptureError, CaptureFolder, CaptureTake
from training.capture.landmarks import Detector, cached_landmarks
from training.capture.texture import TextureExtractor, View, pull_push
from training.data.dataset import DatasetWriter
from training.provenance import git_commit

MASK_LEVEL = 28
"""A pixel is foreground where a channel differs from the clean plate by more than this."""
SCHEME = "mediapipe-478"


MEMORY_SHARE = 0.6
"""A take's decoded videos may use at most this share of the machine's memory."""


def check_capture(folder: CaptureFolder) -> None:
    """What the build needs beyond the format (``CaptureError`` naming the file): the
    runtime's frame rate, and takes whose videos fit in memory decoded (they are decoded
    whole, every camera at once)."""
    import os

    from avatar_runtime.text.frames import FPS

    if abs(folder.fps - FPS) > 1e-6:
        raise CaptureError(f"{folder.root / 'capture.json'}: fps is {folder.fps:g}, and avatar "
                           f"build needs {FPS} (the runtime's frame rate); resample the videos, "
                           f"e.g. ffmpeg -i IN -r {FPS} OUT", folder.root / "capture.json", "fps")
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return
    for take in [*folder.takes.values(), *folder.speech.values()]:
        need = sum(v.size[0] * v.size[1] * 3 * v.n_frames for v in take.videos.values())
        if need > MEMORY_SHARE * memory:
            raise CaptureError(f"{take.root}: its videos decode to {need / 2**30:.1f} GiB, more "
                               f"than {MEMORY_SHARE:.0%} of this machine's "
                               f"{memory / 2**30:.0f} GiB; split it into shorter takes",
                               take.root)  # fmt: skip


def square_crop(cam: PinholeCamera, size: int) -> tuple[tuple[int, int, int], PinholeCamera]:
    """The centre square ``(x0, y0, side)`` of a camera's image, and the camera of that square
    resized to ``size`` (pixel centres at integers: u' = (u - x0 + 0.5) s - 0.5)."""
    side = min(cam.width, cam.height)
    x0, y0 = (cam.width - side) // 2, (cam.height - side) // 2
    s = size / side
    return (x0, y0, side), replace(cam, width=size, height=size, fx=cam.fx * s, fy=cam.fy * s,
                                   cx=(cam.cx - x0 + 0.5) * s - 0.5,
                                   cy=(cam.cy - y0 + 0.5) * s - 0.5)  # fmt: skip


def _resize(images: np.ndarray, box: tuple[int, int, int], size: int) -> np.ndarray:
    from PIL import Image

    x0, y0, side = box
    out = np.empty((len(images), size, size, 3), np.uint8)
    for i, im in enumerate(images):
        crop = Image.fromarray(np.ascontiguousarray(im[y0 : y0 + side, x0 : x0 + side]))
        out[i] = np.asarray(crop.resize((size, size), Image.BILINEAR)
                            if side != size else crop)  # fmt: skip
    return out


def estimate_masks(frames: np.ndarray, plate: np.ndarray) -> np.ndarray:
    """(T, H, W) bool foreground by difference from the clean plate (module docstring)."""
    from scipy import ndimage

    out = np.zeros(frames.shape[:3], bool)
    for i, f in enumerate(frames):
        diff = np.abs(f.astype(np.int16) - plate.astype(np.int16)).max(axis=-1) > MASK_LEVEL
        diff = ndimage.binary_opening(diff, iterations=1)
        lab, n = ndimage.label(diff)
        if n:
            big = 1 + int(np.argmax(ndimage.sum(diff, lab, range(1, n + 1))))
            out[i] = ndimage.binary_fill_holes(lab == big)
    return out


def take_visemes(take: CaptureTake, n_frames: int, fps: float, aligner=None):
    """(n_frames,) viseme IDs and the timed phonemes of a take, from its audio and transcript."""
    from avatar_runtime.speech.aligner import Aligner
    from avatar_runtime.speech.decode import decode_audio

    audio = decode_audio(take.audio.read_bytes(), 16000, max_s=24 * 3600)
    alignment = (aligner or Aligner()).align(audio, take.transcript)
    vis = alignment.visemes(int(round(fps)))
    out = np.zeros(n_frames, np.int64)  # silence past the audio's end
    out[: min(n_frames, len(vis))] = vis[:n_frames]
    return out, alignment


def load_fit(path: Path) -> FitResult:
    """A take's fit as ``fit_capture_take`` cached it."""
    with np.load(path) as z:
        return FitResult(z["pose"], z["b"], z["shape"], z["rms_px"], float(z["cost"]),
                         int(z["nfev"]))  # fmt: skip


def fit_capture_take(folder: CaptureFolder, take: CaptureTake, frames: dict[str, np.ndarray],
                     detector: Detector, template, shape: np.ndarray | None,
                     cache: Path) -> FitResult:  # fmt: skip
    """The fit of one take (module docstring, steps 1-2) from the cameras that filmed it, from
    ``cache`` when it holds it."""
    if cache.is_file():
        return load_fit(cache)
    lm, vertices, weights = load_correspondence(SCHEME)
    observed = {}
    for name in take.cameras:
        cal = folder.calibration.cameras[name]
        found = cached_landmarks(take.root, name, lambda n=name: frames[n], detector,
                                 take.n_frames, tuple(cal.image_size))  # fmt: skip
        if found.scheme != SCHEME:
            raise CaptureError(f"{take.root}/landmarks/{name}.json has scheme {found.scheme!r}; "
                               f"the correspondence table knows {SCHEME!r}",
                               take.root / "landmarks" / f"{name}.json", "scheme")  # fmt: skip
        observed[name] = undistort_points(found.points, np.asarray(cal.K),
                                          np.asarray(cal.dist))[:, lm]  # fmt: skip
    if not any(np.isfinite(o).any() for o in observed.values()):
        raise CaptureError(f"{take.root}: the detector found no face in any frame of any camera",
                           take.root)  # fmt: skip
    init = np.zeros(6)  # facing the rig at the world origin (docs/capture.md)
    cameras = {name: folder.cameras[name] for name in take.cameras}
    fit = fit_take(cameras, observed, template, vertices, weights=weights, init_pose=init,
                   shape=shape, bias=load_bias(SCHEME, len(lm)))  # fmt: skip
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache.with_suffix(".partial.npz"), pose=fit.pose, b=fit.b, shape=fit.shape,
             rms_px=fit.rms_px, cost=fit.cost, nfev=fit.nfev)  # fmt: skip
    cache.with_suffix(".partial.npz").replace(cache)
    return fit


def views_at(folder: CaptureFolder, frames: dict[str, np.ndarray], i: int) -> list[View]:
    """Frame ``i`` of every camera in ``frames`` (camera -> a take's decoded footage)."""
    cal = folder.calibration.cameras
    return [View(folder.cameras[c], np.asarray(cal[c].dist, np.float64), frames[c][i])
            for c in frames]  # fmt: skip


class Crops:
    """Per-frame mouth and eye crops with the nearest keyframe's labels (computed lazily)."""

    def __init__(self, ex: TextureExtractor, rects: dict[str, tuple[int, int, int, int]],
                 keyframe_every: int, reference: int) -> None:  # fmt: skip
        self.ex, self.rects, self.every, self.reference = ex, rects, keyframe_every, reference
        self.parts = {r: ex.texels.select(rect) for r, rect in rects.items()}
        self.idx = np.concatenate(list(self.parts.values()))
        self._key: tuple[int, np.ndarray, np.ndarray] | None = None

    def frame(self, fit: FitResult, views_of: Callable[[int], list[View]], i: int,
              n: int, static: np.ndarray) -> dict[str, np.ndarray]:  # fmt: skip
        k = min(int(round(i / self.every)) * self.every, (n - 1) // self.every * self.every)
        if self._key is None or self._key[0] != k:
            views = views_of(k)
            key = self.ex.keyframe(fit.b[k], fit.pose[k], views, self.reference)
            self._key = (k, key, self.ex.blend_weights(key.labels, len(views), self.idx))
        _, key, blend = self._key
        col, wt = self.ex.extract(fit.b[i], fit.pose[i], views_of(i), key, self.idx, blend)
        out, at = {}, 0
        for region, (x, y, w, h) in self.rects.items():
            idx = self.parts[region]
            part = slice(at, at + len(idx))
            at += len(idx)
            crop = static[y : y + h, x : x + w, :3].astype(np.float32) / 255.0
            ys, xs = self.ex.texels.ys[idx] - y, self.ex.texels.xs[idx] - x
            a = np.minimum(wt[part], 1.0)[:, None]
            crop[ys, xs] = col[part] * a + crop[ys, xs] * (1 - a)
            out[region] = np.clip(np.rint(crop * 255), 0, 255).astype(np.uint8)
        return out


def reference_view(ex: TextureExtractor, fit: FitResult, views: list[View], i: int) -> int:
    """The view whose colours the others are matched to: the one that sees the most texels of
    the first keyframe (the most frontal camera, as a rule)."""
    per_view, _ = ex.observe(fit.b[i], fit.pose[i], views, ex.depth_set)
    return int(np.argmax([vis.sum() for vis, _, _ in per_view]))


def static_atlas(ex: TextureExtractor, keys: list[tuple[FitResult, list[View], int]],
                 template_atlas: np.ndarray,
                 reference: int) -> tuple[np.ndarray, float]:  # fmt: skip
    """The atlas averaged over keyframes (module docstring), unseen texels filled by
    pull-push; returns it (H, W, 4) uint8 and which texels of the texel map a view saw."""
    t = ex.texels
    idx = np.arange(len(t.tri))
    acc = np.zeros((len(idx), 3))
    wsum = np.zeros(len(idx))
    for fit, views, i in keys:
        key = ex.keyframe(fit.b[i], fit.pose[i], views, reference)
        col, wt = ex.extract(fit.b[i], fit.pose[i], views, key, idx)
        acc += col * wt[:, None]
        wsum += wt
    w, h = t.size
    image = np.zeros((h, w, 3))
    weight = np.zeros((h, w))
    seen = wsum > 0
    image[t.ys[seen], t.xs[seen]] = acc[seen] / wsum[seen, None]
    weight[t.ys[seen], t.xs[seen]] = 1.0
    filled = pull_push(image, weight)
    out = template_atlas.copy()
    out[..., :3] = np.clip(np.rint(filled * 255), 0, 255).astype(np.uint8)
    return out, seen


DONE_TAKES = "dataset_takes.json"
"""In the work folder: the takes whose images this stage wrote whole, and the key of its inputs."""


def _inputs_key(capture: Path, fits: dict[str, FitResult], *numbers: int) -> str:
    h = hashlib.sha256(json.dumps([str(capture.resolve()), SCHEME, MASK_LEVEL, *numbers]).encode())
    for name, fit in fits.items():
        h.update(name.encode())
        for a in (fit.pose, fit.b, fit.shape):
            h.update(np.ascontiguousarray(a, np.float64).tobytes())
    return h.hexdigest()


def _kept_takes(out: Path, record: Path, key: str) -> tuple[str, ...]:
    """The takes an interrupted run with the same inputs finished in ``out``; everything else
    it left there is deleted, so the run goes on from the first unfinished take."""
    doc = json.loads(record.read_text()) if record.is_file() else {}
    kept = tuple(doc.get("takes", ())) if doc.get("key") == key else ()
    if out.exists():
        stale = [p for p in out.iterdir() if p.name != "takes"]
        stale += [p for p in (out / "takes").glob("*") if p.name not in kept]
        for p in stale:
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    return tuple(n for n in kept if (out / "takes" / n).is_dir())


def capture_to_dataset(capture: str | Path, out: str | Path, work: str | Path, *, size: int,
                       keyframe_every: int, static_keyframes: int, detector: Detector,
                       config: dict[str, Any], resume: bool = False,
                       progress: Callable[[str, float], None] | None = None) -> dict[str, Any]:
    """Write the dataset of capture folder ``capture`` to the new directory ``out`` (module
    docstring); ``work`` keeps the per-take fits and the finished takes for resuming;
    ``static_keyframes`` frames, spread over every take, are averaged into the static atlas.
    With ``resume``, ``out`` may hold an interrupted run's output: the takes it finished with
    the same inputs are kept, and the rest is written again. Returns the manifest."""
    from PIL import Image

    from training.head.build import build_head

    t0 = time.perf_counter()
    folder = CaptureFolder(capture)
    check_capture(folder)
    work = Path(work)
    report = progress or (lambda stage, frac: None)
    plates = {}
    for c in folder.cameras:
        plate = folder.background(c)
        if plate is None:
            raise CaptureError(f"{folder.root}/backgrounds/{c}.png is missing: avatar build needs "
                               "each camera's clean plate (the empty background) for the matte",
                               folder.root / "backgrounds" / f"{c}.png")  # fmt: skip
        plates[c] = plate
    template = build_head()[0]
    names = list(folder.takes)
    n_total = sum(folder.takes[n].n_frames for n in names)
    fits: dict[str, FitResult] = {}
    shape = None
    spread = np.linspace(0, n_total - 1, static_keyframes).round().astype(int)
    keys, offset = [], 0  # the static atlas's keyframes, taken while each take is decoded
    for k, name in enumerate(names):
        take = folder.takes[name]
        frames = {c: take.frames(c) for c in folder.cameras}
        fits[name] = fit_capture_take(folder, take, frames, detector, template, shape,
                                      work / "fit" / f"{name}.npz")  # fmt: skip
        shape = fits[name].shape
        for g in spread[(spread >= offset) & (spread < offset + take.n_frames)]:
            views = [replace(v, image=v.image.copy())  # not views of the whole take's arrays
                     for v in views_at(folder, frames, int(g - offset))]  # fmt: skip
            keys.append((fits[name], views, int(g - offset)))
        offset += take.n_frames
        report("fit", (k + 1) / (2 * len(names)))
    del frames
    identity = identity_of(shape)
    head, template_atlas, _ = build_head(identity)
    ex = TextureExtractor(head)
    reference = reference_view(ex, *keys[0])
    atlas, seen = static_atlas(ex, keys, template_atlas, reference)
    seen_share = float(seen.mean())
    np.save(work / "atlas_seen.npy", seen)
    del keys
    boxes, cameras = {}, {}
    for c, cam in folder.cameras.items():
        boxes[c], cameras[c] = square_crop(cam, size)
    small_plates = {c: _resize(p[None], boxes[c], size)[0] for c, p in plates.items()}
    rects = {r: getattr(head, f"{r}_rect").pixels(*head.atlas_size) for r in ("mouth", "eyes")}
    last = folder.takes[names[-1]]
    meta = {
        "name": folder.meta.name or Path(capture).name, "config": config, "seed": 0,
        "fps": int(round(folder.fps)), "size": size, "expression_names": [],
        "mouth_shape": [rects["mouth"][3], rects["mouth"][2]],
        "eyes_shape": [rects["eyes"][3], rects["eyes"][2]],
        "mouth_rect": list(head.mouth_rect.as_tuple()),
        "eyes_rect": list(head.eyes_rect.as_tuple()),
        "atlas_size": list(head.atlas_size),
        "validation": [names[-1], max(1, min(500, last.n_frames // 5))],
        "producer": {"tool": "avatar build", "git_commit": git_commit()},
        "capture": {"source": Path(capture).name, "masks": "estimated by plate difference",
                    "gaze": "not estimated (zero); the eye texture carries it",
                    "visemes": "speech aligner", "identity": identity.describe(),
                    "atlas_seen": round(seen_share, 4), "keyframe_every": keyframe_every,
                    "static_keyframes": static_keyframes,
                    "reference_camera": list(folder.cameras)[reference],
                    "fit_rms_px": {n: float(np.nanmean(f.rms_px)) for n, f in fits.items()}},
    }  # fmt: skip
    record = work / DONE_TAKES
    key = _inputs_key(Path(capture), fits, size, keyframe_every, static_keyframes)
    kept = _kept_takes(Path(out), record, key) if resume else ()
    writer = DatasetWriter(out, meta, cameras, small_plates, kept=kept)
    (Path(out) / "head").mkdir()
    head.save_npz(Path(out) / "head" / "mesh.npz")
    (Path(out) / "textures").mkdir()
    Image.fromarray(atlas, "RGBA").save(Path(out) / "textures" / "atlas.png")
    done = 0
    for name in names:
        take, fit = folder.takes[name], fits[name]
        if name in kept:
            writer.adopt_take(name, take.n_frames)
            done += take.n_frames
            continue
        frames = {c: take.frames(c) for c in folder.cameras}
        visemes, alignment = take_visemes(take, take.n_frames, folder.fps)
        tw = writer.begin_take(name, take.n_frames)
        zeros = np.zeros((take.n_frames, 0), np.float32)
        tw.write_params(pose=fit.pose, b=fit.b, w=zeros, gaze=np.zeros((take.n_frames, 2)),
                        visemes=visemes, sentences=[take.transcript],
                        phonemes=alignment.phonemes)  # fmt: skip
        small = {c: _resize(frames[c], boxes[c], size) for c in folder.cameras}
        crops = Crops(ex, rects, keyframe_every, reference)
        for i in range(take.n_frames):
            got = crops.frame(fit, lambda j, fr=frames: views_at(folder, fr, j), i, take.n_frames,
                              atlas)  # fmt: skip
            captured = {c: (small[c][i : i + 1],
                            estimate_masks(small[c][i : i + 1], small_plates[c]))
                        for c in folder.cameras}  # fmt: skip
            tw.write_images(i, got["mouth"][None], got["eyes"][None], captured)
            done += 1
            report("textures", 0.5 + 0.5 * done / n_total)
        tw.flush()
        finished = [t["name"] for t in writer.takes]
        record.with_suffix(".partial").write_text(json.dumps({"key": key, "takes": finished}))
        record.with_suffix(".partial").replace(record)
    manifest = writer.finish()
    manifest["build_seconds"] = round(time.perf_counter() - t0, 1)
    (work / "dataset_stage.json").write_text(json.dumps(meta["capture"], indent=1))
    return manifest
