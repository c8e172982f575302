"""More performances of the synthetic actor, encoded by the face model, for the animation model.

The capture dataset holds 260 s (the paper's 6500 frames), and the animation net learns the
training script by heart on it: on the cpu preset its mouth error on held-out frames is 6x its
training error, and on new sentences z_style barely changes the face (docs/animation.md). A real
project would capture more speech; the synthetic actor can perform more. ``perform_params``
runs the dataset builder's performance and texture painting (``training/data``) for new takes,
without the multi-view rendering the animation model does not read, and encodes them with the
committed face model exactly as ``face_params.encode_takes`` encodes the capture: the encoder
means of the mouth and eye textures with b, and the pose.

The file has the ``params.npz`` format, no validation frames and no style labels (the styles
stay hidden); ``train-animation --extra`` adds its takes to the training frames.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from training.face_params import N_PARAMS, encode_frames, write_extra_params

_CHUNK = 128


@torch.no_grad()
def perform_params(face: str | Path, frames: tuple[int, ...], seed: int, *, fps: int = 25,
                   progress: bool = True, force_styles: list[tuple[str, float]] | None = None,
                   style_values: dict[str, dict[str, float]] | None = None,
                   ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(x, visemes): take ``perfN`` -> (T, 518) float32 parameters and (T,) viseme IDs.

    ``force_styles``: one ``(style, intensity)`` per take for the whole take (default: the
    actor's drawn timelines); ``style_values``: the style table (``perform_take``). Both are for
    evaluation takes, whose styles the evaluation knows."""
    if force_styles is not None and len(force_styles) != len(frames):
        raise ValueError(f"{len(force_styles)} forced styles for {len(frames)} takes")
    from avatar_runtime.text.frontend import TextFrontend
    from training.data.motion import perform_take
    from training.data.textures import TexturePainter
    from training.head.build import build_head
    from training.train_face import load_face_model

    head, atlas, _ = build_head()
    painter, frontend = TexturePainter(head, atlas), TextFrontend()
    models = {r: load_face_model(face, r)[0] for r in ("mouth", "eyes")}
    xs, vis = {}, {}
    bar = tqdm(total=sum(frames), desc="perform", unit="frame", disable=not progress)
    for k, (n, seq) in enumerate(zip(frames, np.random.SeedSequence(seed).spawn(len(frames)),
                                     strict=True)):
        perf = perform_take(head, frontend, n, np.random.default_rng(seq), fps=fps,
                            force_style=None if force_styles is None else force_styles[k],
                            style_values=style_values)
        x = np.zeros((n, N_PARAMS), np.float32)
        for i in range(0, n, _CHUNK):
            j = min(i + _CHUNK, n)
            mouth, eyes = painter.paint_batch(perf.w[i:j], perf.gaze[i:j])
            x[i:j] = encode_frames(models, mouth[..., :3], eyes[..., :3],
                                   np.asarray(perf.b[i:j], np.float32), perf.pose[i:j])
            bar.update(j - i)
        xs[f"perf{k + 1}"], vis[f"perf{k + 1}"] = x, perf.visemes.astype(np.int64)
    bar.close()
    return xs, vis


def write_performances(path: str | Path, face: str | Path, frames: tuple[int, ...], seed: int,
                       *, fps: int = 25, progress: bool = True) -> Path:
    """Perform, encode and store the takes in the ``params.npz`` format (no validation)."""
    face = Path(face)
    x, vis = perform_params(face, frames, seed, fps=fps, progress=progress)
    weights = b"".join((face / f"{r}.safetensors").read_bytes() for r in ("mouth", "eyes"))
    tag = f"{hashlib.sha256(weights).hexdigest()}:{seed}:{list(frames)}:{fps}"
    return write_extra_params(path, x, vis, fps, hashlib.sha256(tag.encode()).hexdigest())
