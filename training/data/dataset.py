"""The capture dataset format, its writer and the one loader every trainer uses.

A dataset is what a multi-view performance capture produces (paper Sec. 3): per frame the rigid
pose T, the blendshape weights b, the dynamic mouth and eye textures, and the camera images, plus
per camera the calibration and a clean background plate. The synthetic actor writes it; a real
capture would write the same files (``docs/dataset.md``)::

    <root>/
      dataset.json               manifest: format, config, fps, sizes, takes, every file's sha256
      cameras.json               name -> intrinsics + extrinsics (PinholeCamera.as_dict())
      backgrounds/<cam>.png      the empty background frame of each camera
      takes/<take>/params.npz    pose (T,6), b (T,6), w (T,E), gaze (T,2) float32; visemes (T,)
      takes/<take>/phonemes.json {"sentences": [...], "phonemes": [{phoneme, start_s, end_s}, ...]}
      takes/<take>/mouth.npy     (T, h, w, 3) uint8 dynamic mouth texture (the atlas mouth rect)
      takes/<take>/eyes.npy      (T, h, w, 3) uint8 dynamic eye texture
      takes/<take>/frames_<cam>.npy  (T, H, W, 3) uint8 captured frames
      takes/<take>/masks_<cam>.npy   (T, H, ceil(W/8)) uint8 bit-packed ground-truth masks
      hidden/                    synthetic only: the hidden style labels (evaluation reads them)

Arrays are plain ``.npy`` (``allow_pickle=False``) opened as read-only memory maps, so a trainer
reads only the frames it samples. ``w`` (the full expression weights) and the masks are what only a
synthetic actor can provide; trainers use ``b``, ``pose``, textures and frames. The loader never
opens the hidden labels: they are for evaluation (``training.evaluate.hidden``) and a test checks
that no training module reads them.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib.format import open_memmap

from avatar_runtime.errors import AvatarError
from avatar_runtime.render.camera import PinholeCamera
from avatar_runtime.render.head import HeadModel
from avatar_runtime.text.timings import TimedPhoneme

FORMAT = "avatar-capture"
FORMAT_VERSION = 1
MANIFEST = "dataset.json"
PARAM_KEYS = ("pose", "b", "w", "gaze", "visemes")


class DatasetError(AvatarError):
    """A dataset directory is missing files, has wrong shapes, or fails its checksums."""


def sha256_file(path: Path) -> str:
    """Streaming sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            h.update(chunk)
    return h.hexdigest()


@dataclass
class TakeWriter:
    """Memory-mapped outputs of one take, filled chunk by chunk by the builder."""

    dir: Path
    n_frames: int
    mouth: np.ndarray
    eyes: np.ndarray
    frames: dict[str, np.ndarray]
    masks: dict[str, np.ndarray]

    def write_images(
        self,
        start: int,
        mouth: np.ndarray,
        eyes: np.ndarray,
        captured: dict[str, tuple[np.ndarray, np.ndarray]],
    ) -> None:
        """Store frames ``start : start + N``: textures (N,h,w,3|4), per camera (frames, masks)."""
        stop = start + len(mouth)
        self.mouth[start:stop] = mouth[..., :3]
        self.eyes[start:stop] = eyes[..., :3]
        for cam, (frames, masks) in captured.items():
            self.frames[cam][start:stop] = frames
            self.masks[cam][start:stop] = np.packbits(masks, axis=-1)

    def write_params(
        self,
        *,
        pose: np.ndarray,
        b: np.ndarray,
        w: np.ndarray,
        gaze: np.ndarray,
        visemes: np.ndarray,
        sentences: list[str],
        phonemes: list[TimedPhoneme],
    ) -> None:
        """Store the per-frame parameters and the script of the take."""
        arrays = {"pose": pose, "b": b, "w": w, "gaze": gaze}
        for name, a in arrays.items():
            if a.shape[0] != self.n_frames:
                raise DatasetError(f"{name} has {a.shape[0]} frames, the take has {self.n_frames}")
        np.savez(
            self.dir / "params.npz",
            visemes=np.asarray(visemes, dtype=np.int64),
            **{k: np.asarray(v, dtype=np.float32) for k, v in arrays.items()},
        )
        doc = {
            "sentences": sentences,
            "phonemes": [
                {"phoneme": p.phoneme, "start_s": p.start_s, "end_s": p.end_s} for p in phonemes
            ],
        }
        (self.dir / "phonemes.json").write_text(json.dumps(doc, indent=0))

    def flush(self) -> None:
        """Flush the memory maps to disk."""
        for a in [self.mouth, self.eyes, *self.frames.values(), *self.masks.values()]:
            a.flush()


class DatasetWriter:
    """Writes a dataset directory; ``finish`` hashes every file into the manifest.

    Args:
        root: the directory (created; must be empty or absent).
        meta: the manifest's descriptive fields (name, config, seed, fps, size, expression
            names, texture shapes, validation split, producer ...).
        cameras: name -> camera.
        backgrounds: name -> (H, W, 3) uint8 plate.
        kept: takes an earlier, interrupted writer of the same dataset finished under
            ``root/takes`` (the capture build's per-take resume); the root may hold nothing
            else, and ``adopt_take`` lists each of them again.
    """

    def __init__(
        self,
        root: str | Path,
        meta: dict[str, Any],
        cameras: dict[str, PinholeCamera],
        backgrounds: dict[str, np.ndarray],
        kept: tuple[str, ...] = (),
    ) -> None:
        from PIL import Image

        self.root = Path(root)
        if self.root.exists() and any(self._unexpected(kept)):
            raise DatasetError(f"{self.root} is not empty; choose a new output directory")
        (self.root / "backgrounds").mkdir(parents=True, exist_ok=True)
        (self.root / "takes").mkdir(exist_ok=True)
        self.meta = dict(meta)
        self.cameras = cameras
        self.takes: list[dict[str, Any]] = []
        (self.root / "cameras.json").write_text(
            json.dumps({k: c.as_dict() for k, c in cameras.items()}, indent=1)
        )
        for name, plate in backgrounds.items():
            Image.fromarray(plate, "RGB").save(self.root / "backgrounds" / f"{name}.png")

    def _unexpected(self, kept: tuple[str, ...]) -> Iterator[Path]:
        for p in self.root.iterdir():
            if p.name != "takes":
                yield p
            else:
                yield from (t for t in p.iterdir() if t.name not in kept)

    def adopt_take(self, name: str, n_frames: int) -> None:
        """List take ``name``, written whole by an earlier writer (``kept``); its files are
        checked for presence and frame count, and hashed by ``finish`` like the others."""
        d = self.root / "takes" / name
        arrays = ["mouth.npy", "eyes.npy", *(f"{k}_{c}.npy" for c in self.cameras
                                              for k in ("frames", "masks"))]  # fmt: skip
        for file in [*arrays, "params.npz", "phonemes.json"]:
            if not (d / file).is_file():
                raise DatasetError(f"{d / file} is missing; delete {d} to write the take again")
        for file in arrays:
            got = np.load(d / file, mmap_mode="r").shape[0]
            if got != n_frames:
                raise DatasetError(f"{d / file} has {got} frames, the take has {n_frames}; "
                                   f"delete {d} to write the take again")  # fmt: skip
        self.takes.append({"name": name, "n_frames": n_frames})

    def begin_take(self, name: str, n_frames: int) -> TakeWriter:
        """Create the memory-mapped arrays of take ``name``."""
        d = self.root / "takes" / name
        d.mkdir(parents=True)
        size = int(self.meta["size"])
        (mh, mw), (eh, ew) = self.meta["mouth_shape"], self.meta["eyes_shape"]

        def mm(file: str, shape: tuple[int, ...]) -> np.ndarray:
            return open_memmap(d / file, mode="w+", dtype=np.uint8, shape=(n_frames, *shape))

        self.takes.append({"name": name, "n_frames": n_frames})
        return TakeWriter(
            d,
            n_frames,
            mm("mouth.npy", (mh, mw, 3)),
            mm("eyes.npy", (eh, ew, 3)),
            {c: mm(f"frames_{c}.npy", (size, size, 3)) for c in self.cameras},
            {c: mm(f"masks_{c}.npy", (size, (size + 7) // 8)) for c in self.cameras},
        )

    def finish(self, *, unlisted: tuple[str, ...] = ()) -> dict[str, Any]:
        """Hash every file into ``dataset.json``, except the manifest and the top-level folders
        named in ``unlisted`` (the builder keeps the hidden labels out of the manifest)."""
        manifest = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            **self.meta,
            "cameras": list(self.cameras),
            "takes": self.takes,
            "files": _file_entries(self.root, unlisted),
        }
        (self.root / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True))
        return manifest


def _file_entries(root: Path, unlisted: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    files = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root)
        if path.is_file() and rel.as_posix() != MANIFEST and rel.parts[0] not in unlisted:
            files[rel.as_posix()] = {"sha256": sha256_file(path), "size": path.stat().st_size}
    return files


def rehash_dataset(root: str | Path, **meta: Any) -> dict[str, Any]:
    """Re-hash every listed file of the dataset at ``root`` into its manifest, with the
    top-level ``meta`` fields replaced: for a tool that rewrites a dataset's files in place
    (benchmarks/eval_capture_bundle.py). Returns the manifest."""
    root = Path(root)
    doc = json.loads((root / MANIFEST).read_text())
    listed = {Path(rel).parts[0] for rel in doc["files"]}
    unlisted = tuple(p.name for p in root.iterdir() if p.is_dir() and p.name not in listed)
    doc = {**doc, **meta, "files": _file_entries(root, unlisted)}
    (root / MANIFEST).write_text(json.dumps(doc, indent=1, sort_keys=True))
    return doc


@dataclass(frozen=True)
class Take:
    """One take of a dataset: parameters in memory, images as read-only memory maps.

    Attributes:
        name: the take's folder name.
        n_frames: T.
        pose, b, w, gaze: (T, 6), (T, 6), (T, E), (T, 2) float32.
        visemes: (T,) int64, one viseme ID per frame.
        sentences: the script.
        phonemes: the timed phonemes of the whole take.
        mouth, eyes: (T, h, w, 3) uint8 dynamic textures.
    """

    name: str
    dir: Path
    n_frames: int
    size: int
    pose: np.ndarray
    b: np.ndarray
    w: np.ndarray
    gaze: np.ndarray
    visemes: np.ndarray
    sentences: list[str]
    phonemes: list[TimedPhoneme]
    mouth: np.ndarray
    eyes: np.ndarray

    def frames(self, camera: str) -> np.ndarray:
        """(T, H, W, 3) uint8 captured frames of ``camera`` (memory-mapped)."""
        return _load(self.dir / f"frames_{camera}.npy", mmap=True)

    def masks(self, camera: str, index: int | slice = slice(None)) -> np.ndarray:
        """Ground-truth foreground masks (T', H, W) bool of ``camera``: for evaluation only."""
        packed = _load(self.dir / f"masks_{camera}.npy", mmap=True)[index]
        return np.unpackbits(packed, axis=-1, count=self.size).astype(bool)


def _load(path: Path, *, mmap: bool = False) -> np.ndarray:
    if not path.is_file():
        raise DatasetError(f"{path} is missing")
    try:
        return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path} is not a readable .npy array: {exc}") from exc


class CaptureDataset:
    """The loader of a capture dataset (synthetic or real); every trainer reads through it.

    Args:
        root: the dataset directory.
        verify: hash every file against the manifest first (slow on a full dataset).

    Raises:
        DatasetError: missing manifest or files, a wrong format, or a checksum mismatch.
    """

    def __init__(self, root: str | Path, *, verify: bool = False) -> None:
        self.root = Path(root)
        try:
            self.manifest: dict[str, Any] = json.loads((self.root / MANIFEST).read_text())
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{self.root / MANIFEST} is missing or not JSON: {exc}") from exc
        if (self.manifest.get("format"), self.manifest.get("format_version")) != (
            FORMAT,
            FORMAT_VERSION,
        ):
            raise DatasetError(f"{self.root} is not an {FORMAT} v{FORMAT_VERSION} dataset")
        self.fps = int(self.manifest["fps"])
        self.size = int(self.manifest["size"])
        self.expression_names = tuple(self.manifest["expression_names"])
        cams = json.loads((self.root / "cameras.json").read_text())
        self.cameras = {
            name: PinholeCamera.from_dict(cams[name]) for name in self.manifest["cameras"]
        }
        self.take_names = [t["name"] for t in self.manifest["takes"]]
        if verify:
            self.verify()

    @property
    def content_hash(self) -> str:
        """The data hash a checkpoint records: sha256 of the manifest (which lists every file's
        sha256) without its ``producer``, as canonical JSON, so byte-identical data built at
        two commits has one hash. (Before 2026-12-18 it hashed the manifest file whole,
        producer commit included: a rebuild at any other commit had another hash.)"""
        doc = {k: v for k, v in self.manifest.items() if k != "producer"}
        canonical = json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(canonical).hexdigest()

    def verify(self) -> None:
        """Check every listed file's size and sha256."""
        for rel, entry in self.manifest["files"].items():
            path = self.root / rel
            if not path.is_file() or path.stat().st_size != entry["size"]:
                raise DatasetError(f"{rel} is missing or has the wrong size")
            if sha256_file(path) != entry["sha256"]:
                raise DatasetError(f"{rel} does not match its sha256 in {MANIFEST}")

    def background(self, camera: str) -> np.ndarray:
        """(H, W, 3) uint8 clean background plate of ``camera``."""
        from PIL import Image

        with Image.open(self.root / "backgrounds" / f"{camera}.png") as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()

    def head(self) -> tuple[HeadModel, np.ndarray]:
        """The head whose blendshapes the dataset's b weigh, and its (H, W, 4) atlas: the
        dataset's own ``head/mesh.npz`` and ``textures/atlas.png`` (a captured actor, written by
        ``avatar build``), else, for a dataset of ``avatar synth``, the procedural head."""
        mesh, atlas = self.root / "head" / "mesh.npz", self.root / "textures" / "atlas.png"
        if mesh.is_file() and atlas.is_file():
            from avatar_runtime.render.head import load_atlas

            return HeadModel.load_npz(mesh), load_atlas(atlas)
        if self.manifest.get("producer", {}).get("tool") != "avatar synth":
            raise DatasetError(f"{self.root} has no head/mesh.npz and textures/atlas.png, and "
                               "was not made by 'avatar synth' (whose head is the procedural one)")
        from training.head.build import build_head

        head, atlas, _ = build_head()
        return head, atlas

    def take_params(self, name: str) -> dict[str, np.ndarray]:
        """Take ``name``'s per-frame parameters (``PARAM_KEYS``) alone, without its textures
        and frames."""
        if name not in self.take_names:
            raise DatasetError(f"no take {name!r}; takes: {', '.join(self.take_names)}")
        with np.load(self.root / "takes" / name / "params.npz", allow_pickle=False) as p:
            return {k: p[k] for k in PARAM_KEYS}

    def take(self, name: str) -> Take:
        """Open take ``name``."""
        params = self.take_params(name)
        d = self.root / "takes" / name
        doc = json.loads((d / "phonemes.json").read_text())
        phonemes = [TimedPhoneme(x["phoneme"], x["start_s"], x["end_s"]) for x in doc["phonemes"]]
        return Take(
            name,
            d,
            int(params["pose"].shape[0]),
            self.size,
            params["pose"],
            params["b"],
            params["w"],
            params["gaze"],
            params["visemes"],
            doc["sentences"],
            phonemes,
            _load(d / "mouth.npy", mmap=True),
            _load(d / "eyes.npy", mmap=True),
        )

    def takes(self) -> Iterator[Take]:
        """Every take, in order."""
        for name in self.take_names:
            yield self.take(name)

    def split(self) -> tuple[list[tuple[str, slice]], list[tuple[str, slice]]]:
        """``(train, validation)`` frame ranges; validation is the manifest's held-out range
        (the paper: the first 500 frames of take 3), training is everything else."""
        v_name, v_frames = self.manifest["validation"]
        train, val = [], []
        for t in self.manifest["takes"]:
            if t["name"] == v_name:
                val.append((t["name"], slice(0, v_frames)))
                if v_frames < t["n_frames"]:
                    train.append((t["name"], slice(v_frames, t["n_frames"])))
            else:
                train.append((t["name"], slice(0, t["n_frames"])))
        return train, val
