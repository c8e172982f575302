"""The per-frame animation parameters: after the face model is trained, every captured frame is
518 numbers, ``x = [z_mouth (256), z_eyes (256), T (6)]`` (paper Sec. 3), the targets of the
animation trainer (Sec. 4).

``encode_takes`` runs both encoders (the posterior means, not samples: the animation net should
learn the expression, not the encoder's noise) over every frame of every take; ``write_params``
stores them beside each frame's viseme ID in one ``.npz`` that the animation trainer reads
with ``load_params`` and no capture dataset at all, so a fresh machine can train the animation
model from the committed artifacts. Values are stored as float16 (the latents are O(1) and the
animation loss is an MSE, so 3 significant digits are far below its noise floor).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from training.data.dataset import CaptureDataset
from training.data.face_frames import region_array, working_tex
from training.models.face_vae import FaceVAE

#: Where each part sits in the 518-d vector.
Z_MOUTH = slice(0, 256)
Z_EYES = slice(256, 512)
POSE = slice(512, 518)
N_PARAMS = 518
FORMAT = "avatar-face-params"
FORMAT_VERSION = 1
_CHUNK = 128


@dataclass(frozen=True)
class FaceParams:
    """The parameters of a dataset's takes.

    Attributes:
        x: take -> (T, 518) float32.
        visemes: take -> (T,) int64 OVR-15 viseme IDs at ``fps``.
        validation: (take, n): the first n frames of that take are held out.
        fps: frames per second.
        data_hash: the capture dataset's content hash.
    """

    x: dict[str, np.ndarray]
    visemes: dict[str, np.ndarray]
    validation: tuple[str, int]
    fps: int
    data_hash: str


@torch.no_grad()
def encode_frames(models: dict[str, FaceVAE], mouth: np.ndarray, eyes: np.ndarray,
                  b: np.ndarray, pose: np.ndarray) -> np.ndarray:  # fmt: skip
    """(T, 518) float32 of T frames: both regions' encoder means of the (T, h, w, 3) uint8
    crops with b, and the pose."""
    n = len(pose)
    x = np.zeros((n, N_PARAMS), dtype=np.float32)
    x[:, POSE] = pose
    for region, part, src in (("mouth", Z_MOUTH, mouth), ("eyes", Z_EYES, eyes)):
        model = models[region].eval()
        for i in range(0, n, _CHUNK):
            j = min(i + _CHUNK, n)
            tex = working_tex(src[i:j], model.shape).float().div_(255.0)
            mu, _ = model.encode(tex, torch.from_numpy(np.array(b[i:j])).float())
            x[i:j, part] = mu.numpy()
    return x


def encode_takes(ds: CaptureDataset, models: dict[str, FaceVAE]) -> dict[str, np.ndarray]:
    """Take -> (T, 518) float32: both regions' encoder means and the pose of every frame."""
    return {take.name: encode_frames(models, region_array(take, "mouth"),
                                     region_array(take, "eyes"), take.b, take.pose)
            for take in ds.takes()}  # fmt: skip


def write_params(path: str | Path, ds: CaptureDataset, x: dict[str, np.ndarray]) -> Path:
    """Store ``x`` (``encode_takes``) with the takes' visemes in one compressed npz."""
    arrays: dict[str, np.ndarray] = {
        "format": np.array(f"{FORMAT}/{FORMAT_VERSION}"),
        "takes": np.array(list(x)),
        "validation_take": np.array(ds.manifest["validation"][0]),
        "validation_frames": np.array(int(ds.manifest["validation"][1])),
        "fps": np.array(ds.fps),
        "data_hash": np.array(ds.content_hash),
    }
    for name, values in x.items():
        if values.shape[1:] != (N_PARAMS,):
            raise ValueError(f"take {name}: parameters are {values.shape}, expected (T, 518)")
        arrays[f"x.{name}"] = values.astype(np.float16)
        arrays[f"visemes.{name}"] = ds.take(name).visemes.astype(np.uint8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


def write_extra_params(path: str | Path, x: dict[str, np.ndarray],
                       visemes: dict[str, np.ndarray], fps: int, data_hash: str) -> Path:
    """Store more training takes (no validation frames) in ``write_params``' format: what
    ``merge_params`` adds to a dataset's parameters."""
    arrays: dict[str, np.ndarray] = {
        "format": np.array(f"{FORMAT}/{FORMAT_VERSION}"), "takes": np.array(list(x)),
        "validation_take": np.array(""), "validation_frames": np.array(0),
        "fps": np.array(fps), "data_hash": np.array(data_hash),
    }  # fmt: skip
    for name, values in x.items():
        if values.shape[1:] != (N_PARAMS,) or len(visemes[name]) != len(values):
            raise ValueError(f"take {name}: parameters {values.shape} and "
                             f"{len(visemes[name])} visemes, expected (T, 518) and T")
        arrays[f"x.{name}"] = values.astype(np.float16)
        arrays[f"visemes.{name}"] = visemes[name].astype(np.uint8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


def load_params(path: str | Path) -> FaceParams:
    """Read a ``write_params`` file.

    Raises:
        ValueError: it is not a face-parameters file of this version.
    """
    with np.load(path, allow_pickle=False) as f:
        if "format" not in f or str(f["format"]) != f"{FORMAT}/{FORMAT_VERSION}":
            raise ValueError(f"{path} is not an {FORMAT} v{FORMAT_VERSION} file")
        takes = [str(t) for t in f["takes"]]
        return FaceParams(
            x={t: f[f"x.{t}"].astype(np.float32) for t in takes},
            visemes={t: f[f"visemes.{t}"].astype(np.int64) for t in takes},
            validation=(str(f["validation_take"]), int(f["validation_frames"])),
            fps=int(f["fps"]),
            data_hash=str(f["data_hash"]),
        )


def merge_params(base: FaceParams, extra: FaceParams) -> FaceParams:
    """``base`` plus the takes of ``extra`` (more training frames; ``base`` keeps its validation
    range); the data hash covers both.

    Raises:
        ValueError: a take name is in both, or the frame rates differ.
    """
    clash = sorted(set(base.x) & set(extra.x))
    if clash:
        raise ValueError(f"takes {clash} are in both parameter files")
    if base.fps != extra.fps:
        raise ValueError(f"parameter files at {base.fps} and {extra.fps} fps cannot be merged")
    digest = hashlib.sha256(f"{base.data_hash}+{extra.data_hash}".encode()).hexdigest()
    return FaceParams({**base.x, **extra.x}, {**base.visemes, **extra.visemes}, base.validation,
                      base.fps, digest)


@torch.no_grad()
def decode_params(x: np.ndarray, mouth: FaceVAE, eyes: FaceVAE
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the rasterizer draws for parameters x (N, 518): (b (N, 6), mouth (N, h, w, 3) uint8,
    eyes (N, h, w, 3) uint8), both regions' decoders as the runtime runs them."""
    xt = torch.from_numpy(np.ascontiguousarray(x, np.float32))
    b_m, tex_m = mouth.decode_full(xt[:, Z_MOUTH])
    b_e, tex_e = eyes.decode_full(xt[:, Z_EYES])

    def u8(t: torch.Tensor) -> np.ndarray:
        return (t.clamp(0, 1) * 255 + 0.5).to(torch.uint8).numpy()

    return (b_m + b_e).numpy(), u8(tex_m), u8(tex_e)
