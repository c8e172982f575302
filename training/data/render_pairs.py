"""The neural renderer's training pairs: I_orig at every capture camera, beside the captured frames.

I_orig is what serving will feed the U-Net: each frame's 518 face parameters (``params.npz`` of
the face artifacts) go through the committed face decoders to b and the dynamic textures, and
*our* rasterizer (``avatar_runtime/render/raster.py``) draws them at the capture camera, so
training and serving see the same pixels (the renderer also learns to hide the face model's
reconstruction error). ``build_render_pairs`` writes, into ``out``:

* ``{take}/iorig_{camera}.npy``: (T, H, W, 4) uint8, RGB + the binary raster mask as alpha;
* ``{take}/gains_{camera}.npy``: (T, 3) float32, the camera's colour gains to the reference
  camera (``colour_gains``): ``RenderPairs`` divides the captured frames and plates by them;
* ``{take}/plate_{camera}.npy``: (T, 3) float32, each captured frame's colour over the camera's
  clean plate (``plate_ratios``): ``RenderPairs`` brings the plate to each frame's exposure;
* ``heldout/``: a camera angle no training camera has (``HELDOUT_YAW_DEG`` degrees yaw,
  ``HELDOUT_PITCH_DEG`` pitch), captured by the synthetic actor's rig over the validation frames:
  ``frames.npy``, ``masks.npy`` (ground truth, evaluation only), ``iorig.npy``,
  ``background.png`` and ``camera.json``. A real capture has no such extra view; there,
  evaluate on a camera left out of training instead (``--holdout-camera`` of the trainer);
* ``pairs.json``: the data and face-artifact hashes, cameras, frame counts and the colour
  calibration's reference camera and mean gains (``PAIRS_FORMAT``).

The captured frames and plates stay in the capture dataset; ``RenderPairs`` reads both.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from avatar_runtime.render.camera import PinholeCamera
from training.data.colour_gains import (
    calibrate,
    camera_gains,
    frame_ratios,
    frontal_camera,
    plate_ratios,
)
from training.data.dataset import CaptureDataset, DatasetError, sha256_file
from training.face_params import POSE, decode_params, load_params

PAIRS = "pairs.json"
PAIRS_FORMAT = "avatar-render-pairs/3"
"""/2: the captured frames are colour-calibrated to a reference camera (``colour_gains``); /3:
the plate is brought to each frame's exposure (``plate_ratios``)."""
HELDOUT = "heldout"
HELDOUT_NAME = "cam_heldout"
HELDOUT_YAW_DEG = 22.5
"""Half-way between the frontal and a 45-degree camera."""
HELDOUT_PITCH_DEG = 10.0
"""Looking down a little: no training camera is above eye level."""
_CHUNK = 64


def heldout_camera(size: int) -> PinholeCamera:
    """The held-out view: the rig's framing at ``HELDOUT_YAW_DEG`` yaw, ``HELDOUT_PITCH_DEG``
    above eye level."""
    from training.data.rig import EYE_HEIGHT, FOV_Y_DEG, TARGET

    yaw, pitch, dist = np.radians(HELDOUT_YAW_DEG), np.radians(HELDOUT_PITCH_DEG), 0.62
    eye = TARGET + dist * np.array([np.sin(yaw) * np.cos(pitch), np.sin(pitch),
                                    np.cos(yaw) * np.cos(pitch)])
    eye[1] += EYE_HEIGHT - TARGET[1]
    return PinholeCamera.look_at(eye, TARGET, size=size, fov_y_deg=FOV_Y_DEG)


def _rasterize(raster, cameras: dict[str, PinholeCamera], x: np.ndarray, mouth, eyes,
               out: dict[str, np.ndarray]) -> None:
    """Decode ``x`` once per chunk and draw it from every camera into ``out[camera]``."""
    for i in range(0, len(x), _CHUNK):
        j = min(i + _CHUNK, len(x))
        b, tm, te = decode_params(x[i:j], mouth, eyes)
        for name, cam in cameras.items():
            raster.set_camera(cam)
            out[name][i:j] = raster.render_batch(b, x[i:j, POSE], mouth=tm, eyes=te).rgba


def build_render_pairs(data: str | Path, face: str | Path, out: str | Path, *,
                       heldout: bool = True, progress: bool = True) -> dict[str, Any]:
    """Render I_orig for every frame and capture camera of ``data`` with the face artifacts in
    ``face`` (and, for a synthetic dataset, the held-out view); returns the ``pairs.json`` doc.

    Raises:
        DatasetError: the face parameters were encoded from another dataset.
    """
    from avatar_runtime.render.raster import RasterThread
    from training.train_face import load_face_model

    t0 = time.perf_counter()
    ds, out = CaptureDataset(data), Path(out)
    params = load_params(Path(face) / "params.npz")
    if params.data_hash != ds.content_hash:
        raise DatasetError(f"{face}/params.npz was encoded from another dataset than {data}")
    mouth, _ = load_face_model(face, "mouth")
    eyes, _ = load_face_model(face, "eyes")
    head, atlas = ds.head()
    size = ds.size
    doc: dict[str, Any] = {
        "format": PAIRS_FORMAT, "data_hash": ds.content_hash, "size": size,
        "face_params_sha256": sha256_file(Path(face) / "params.npz"),
        "cameras": list(ds.cameras), "takes": {},
        "colour": {"reference": frontal_camera(ds), "mean_gains": {}},
    }  # fmt: skip
    first = next(iter(ds.cameras.values()))
    bar = tqdm(total=sum(t["n_frames"] for t in ds.manifest["takes"]), unit="frame",
               desc="render-pairs", disable=not progress, mininterval=5.0, file=sys.stderr)
    with RasterThread(head, atlas, first, (size, size)) as raster:
        doc["gl_renderer"] = raster.renderer
        for take in ds.takes():
            (out / take.name).mkdir(parents=True, exist_ok=True)
            paths = {c: out / take.name / f"iorig_{c}.npy" for c in ds.cameras}
            arrays = {c: np.lib.format.open_memmap(p.with_suffix(".tmp.npy"), "w+", np.uint8,
                                                   (take.n_frames, size, size, 4))
                      for c, p in paths.items()}
            _rasterize(raster, ds.cameras, params.x[take.name], mouth, eyes, arrays)
            doc["colour"]["mean_gains"][take.name] = _write_gains(ds, take.name, arrays,
                                                                  doc["colour"]["reference"], out)
            for c, p in paths.items():
                arrays[c].flush()
                p.with_suffix(".tmp.npy").replace(p)
            del arrays
            bar.update(take.n_frames)
            doc["takes"][take.name] = take.n_frames
        if heldout:
            doc["heldout"] = _heldout(ds, params.x, raster, mouth, eyes, head, atlas, out)
    bar.close()
    doc["build_seconds"] = round(time.perf_counter() - t0, 1)
    (out / PAIRS).write_text(json.dumps(doc, indent=1))
    return doc


def _write_gains(ds: CaptureDataset, take: str, iorig: dict[str, np.ndarray], reference: str,
                 out: Path) -> dict[str, list[float]]:
    """Every camera's colour gains over ``take`` into ``{take}/gains_{camera}.npy`` and its
    frames' colour over its plate into ``{take}/plate_{camera}.npy``; returns the gains' means
    (for ``pairs.json``)."""
    opened = ds.take(take)
    ratios = {c: frame_ratios(a, opened.frames(c)) for c, a in iorig.items()}
    try:
        gains = camera_gains(ratios, reference, ds.fps)
        plates = {c: plate_ratios(a, opened.frames(c), ds.background(c))
                  for c, a in iorig.items()}  # fmt: skip
    except ValueError as exc:
        raise DatasetError(f"take {take}: {exc}") from exc
    for c, g in gains.items():
        np.save(out / take / f"gains_{c}.npy", g)
        np.save(out / take / f"plate_{c}.npy", plates[c])
    return {c: [round(float(v), 4) for v in g.mean(0)] for c, g in gains.items()}


def _heldout(ds: CaptureDataset, x: dict[str, np.ndarray], raster, mouth, eyes, head, atlas,
             out: Path) -> dict[str, Any]:
    """Capture the validation frames from the held-out view (synthetic datasets only)."""
    from PIL import Image

    from training.data.capture import CaptureRig

    cfg = ds.manifest.get("config", {})
    if "seed" not in cfg or "detail" not in cfg:
        raise DatasetError(f"{ds.root} is not a synthetic dataset: it has no held-out view to "
                           "render; pass heldout=False and hold out a capture camera instead")
    (v_take, v_n), = [(t, s.stop) for t, s in ds.split()[1]]
    take = ds.take(v_take)
    cam = heldout_camera(ds.size)
    d = out / HELDOUT
    d.mkdir(parents=True, exist_ok=True)
    frames = np.empty((v_n, ds.size, ds.size, 3), np.uint8)
    masks = np.empty((v_n, ds.size, ds.size), bool)
    with CaptureRig(head, atlas, {HELDOUT_NAME: cam}, size=ds.size, seed=int(cfg["seed"]),
                    detail=float(cfg["detail"])) as rig:
        for i in range(0, v_n, _CHUNK):
            j = min(i + _CHUNK, v_n)
            got = rig.capture(take.b[i:j], take.pose[i:j], np.asarray(take.mouth[i:j]),
                              np.asarray(take.eyes[i:j]))[HELDOUT_NAME]
            frames[i:j], masks[i:j] = got
        Image.fromarray(rig.backgrounds[HELDOUT_NAME]).save(d / "background.png")
    iorig = np.empty((v_n, ds.size, ds.size, 4), np.uint8)
    _rasterize(raster, {HELDOUT_NAME: cam}, x[v_take][:v_n], mouth, eyes, {HELDOUT_NAME: iorig})
    np.save(d / "frames.npy", frames)
    np.save(d / "masks.npy", masks)
    np.save(d / "iorig.npy", iorig)
    (d / "camera.json").write_text(json.dumps(cam.as_dict(), indent=1))
    return {"take": v_take, "frames": v_n, "yaw_deg": HELDOUT_YAW_DEG,
            "pitch_deg": HELDOUT_PITCH_DEG}


class RenderPairs:
    """Frames of the renderer's training pairs: I_orig, the captured frame and the camera's
    clean plate at the frame's exposure, the two colour-calibrated to the reference camera
    (``colour_gains``), over the frame ranges ``ranges`` (``CaptureDataset.split``) of
    ``cameras``.

    Raises:
        DatasetError: the pairs were rendered from another dataset or in an older format, or a
            file is missing.
    """

    def __init__(self, pairs: str | Path, ds: CaptureDataset, ranges: list[tuple[str, slice]],
                 cameras: list[str]) -> None:
        pairs = Path(pairs)
        try:
            doc = json.loads((pairs / PAIRS).read_text())
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{pairs / PAIRS} is missing or not JSON (run avatar "
                               f"render-pairs first): {exc}") from exc
        if doc.get("format") != PAIRS_FORMAT:
            raise DatasetError(f"{pairs} holds render pairs of format {doc.get('format')!r}, "
                               f"not {PAIRS_FORMAT!r} (colour-calibrated): run avatar "
                               "render-pairs again")  # fmt: skip
        if doc.get("data_hash") != ds.content_hash:
            raise DatasetError(f"{pairs} was rendered from another dataset than {ds.root}")
        self.doc = doc
        self.sources: list[tuple[np.ndarray, np.ndarray, np.ndarray, str, str, int,
                                 np.ndarray]] = []
        """Per (camera, frame range): (I_orig, frames, plate, take, camera, first frame, colour
        gains, the frames' colour over the plate)."""
        self._takes = {name: ds.take(name) for name, _ in ranges}
        starts = [0]
        for cam in cameras:
            plate = ds.background(cam)
            for take_name, sl in ranges:
                path = pairs / take_name / f"iorig_{cam}.npy"
                gains = path.with_name(f"gains_{cam}.npy")
                exposure = path.with_name(f"plate_{cam}.npy")
                if not (path.is_file() and gains.is_file() and exposure.is_file()):
                    raise DatasetError(f"{path}, its gains or its plate ratios are missing: the "
                                       "pairs are incomplete (run avatar render-pairs again)")
                iorig = np.load(path, mmap_mode="r")
                frames = self._takes[take_name].frames(cam)
                self.sources.append((iorig, frames, plate, take_name, cam, sl.start,
                                     np.load(gains), np.load(exposure)))
                starts.append(starts[-1] + sl.stop - sl.start)
        self._starts = np.array(starts)

    def __len__(self) -> int:
        return int(self._starts[-1])

    def locate(self, i: int) -> tuple[int, int]:
        """(source index, frame index within its take) of pair ``i``."""
        s = int(np.searchsorted(self._starts, i, side="right") - 1)
        return s, self.sources[s][5] + i - int(self._starts[s])

    def get(self, indices) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(I_orig (B, H, W, 4), captured (B, H, W, 3), plate (B, H, W, 3)), all uint8; the
        captured frames and plates in the reference camera's colours, each plate at its frame's
        exposure."""
        rows = [self.locate(int(i)) for i in indices]
        iorig = np.stack([self.sources[s][0][f] for s, f in rows])
        gains = np.stack([self.sources[s][6][f] for s, f in rows])
        exposure = np.stack([self.sources[s][7][f] for s, f in rows])
        frames = calibrate(np.stack([self.sources[s][1][f] for s, f in rows]), gains)
        plates = calibrate(np.stack([self.sources[s][2] for s, _ in rows]), gains / exposure)
        return iorig, frames, plates

    def where(self, i: int) -> tuple[str, str, int]:
        """(take, camera, frame index within the take) of pair ``i``."""
        s, f = self.locate(int(i))
        return self.sources[s][3], self.sources[s][4], f

    def true_masks(self, indices) -> np.ndarray:
        """(B, H, W) bool ground-truth masks (evaluation only)."""
        out = []
        for i in indices:
            take, cam, f = self.where(i)
            out.append(self._takes[take].masks(cam, slice(f, f + 1))[0])
        return np.stack(out)


def heldout_view(pairs: str | Path) -> dict[str, np.ndarray]:
    """The held-out view's arrays: ``iorig``, ``frames``, ``masks`` and ``plate``.

    Raises:
        DatasetError: the pairs have no held-out view.
    """
    from PIL import Image

    d = Path(pairs) / HELDOUT
    if not (d / "iorig.npy").is_file():
        raise DatasetError(f"{pairs} has no held-out view (built with heldout=False?)")
    with Image.open(d / "background.png") as im:
        plate = np.asarray(im.convert("RGB"), np.uint8).copy()
    return {"iorig": np.load(d / "iorig.npy", mmap_mode="r"),
            "frames": np.load(d / "frames.npy", mmap_mode="r"),
            "masks": np.load(d / "masks.npy", mmap_mode="r"), "plate": plate}
