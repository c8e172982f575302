"""A synthetic shoot's true mattes, replayed from its truth folder, to score a build's matte.

``avatar build`` estimates each frame's foreground by difference from the clean plate
(``dataset_stage.estimate_masks``). Those masks miss skin whose colour is near the plate's and
drift with the exposure, so a matte scored against them is capped well below 1 however good the
renderer is. Today's truth-trained default was scored against the rig's true masks; to compare a
build with it the same way, its validation frames need those masks too.

The shoot does not keep them (they would be another video per camera), but it is deterministic:
the same rig (``CaptureRig``: head, cameras, plates and hair strands from the config's seed)
renders the same masks again from the truth's per-frame ``b``, ``pose``, ``w`` and ``gaze``.
The replay proves itself: its frames, through the shoot's exposure without the sensor noise,
must match the capture's decoded frames (``MIN_REPLAY_PSNR``), else the truth, the capture or the
config are not the shoot's, and nothing is written. The masks are cropped and resized like the
dataset's frames (``dataset_stage.square_crop``) and kept in ``<truth>/mattes/``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from training.capture.format import TAKES_DIR, CaptureFolder
from training.capture.synth import SHOOT_FILE, shoot_setup
from training.data.build import SynthConfig, get_config

#: The least PSNR (dB) of the replayed frames against the shot ones: the sensor noise and the
#: codec alone leave about 40 dB; another frame, seed or camera leaves under 25.
MIN_REPLAY_PSNR = 32.0
MATTES_DIR = "mattes"


class ReplayError(ValueError):
    """The replay does not reproduce the shoot: the mattes would not be the frames'."""


def shoot_config(truth: Path, config: str | None = None) -> tuple[SynthConfig, int | None]:
    """The shoot's config and actor (None: the default), from ``<truth>/shoot.json``, or for a
    truth folder shot before it was written, the preset ``config`` of the default actor."""
    record = truth / SHOOT_FILE
    if record.is_file():
        doc = json.loads(record.read_text())
        return get_config(doc["config"], seed=doc["seed"]), doc["actor"]
    if config is None:
        raise FileNotFoundError(f"{record} is missing (the shoot predates it): name the shoot's "
                                "config (avatar synth --config), e.g. --synth-config cpu")
    ident = json.loads((truth / "identity.json").read_text())
    return get_config(config), ident.get("seed")


def replay(truth: Path, capture: Path, config: SynthConfig, actor: int | None, take: str,
           frames: slice) -> tuple[dict[str, np.ndarray], float]:
    """(camera -> (N, H, W) bool true masks of ``frames`` of ``take`` at the capture's size,
    the replay's least PSNR against the capture's frames), once the replay proved itself
    (module docstring).

    Raises:
        ReplayError: the replayed frames do not match the shot ones.
    """
    from training.data.capture import CaptureRig

    params = np.load(truth / TAKES_DIR / take / "params.npz")
    sl = slice(frames.start, min(frames.stop, len(params["b"])))
    setup = shoot_setup(config, actor)
    shot = CaptureFolder(capture).takes[take]
    masks, worst = {}, math.inf
    with CaptureRig(setup.head, setup.atlas, setup.cameras, size=config.size, seed=config.seed,
                    detail=config.detail, hair=setup.hair) as rig:  # fmt: skip
        parts = {c: [] for c in setup.cameras}
        for s in range(sl.start, sl.stop, config.chunk):
            chunk = slice(s, min(s + config.chunk, sl.stop))
            mouth, eyes = setup.painter.paint_batch(params["w"][chunk], params["gaze"][chunk])
            for c, (f, m) in rig.capture(params["b"][chunk], params["pose"][chunk], mouth,
                                         eyes).items():  # fmt: skip
                parts[c].append((setup.shoot.expose(c, f, s, noise=False), m))
    for c, got in parts.items():
        real = shot.frames(c)[sl]
        mine = np.concatenate([f for f, _ in got])
        mse = float(np.mean((mine.astype(np.float32) - real.astype(np.float32)) ** 2))
        psnr = 10 * math.log10(255.0**2 / max(mse, 1e-6))
        worst = min(worst, psnr)
        if psnr < MIN_REPLAY_PSNR:
            raise ReplayError(f"the replay of {take} frames {sl.start}..{sl.stop} at {c} matches "
                              f"the capture's at {psnr:.1f} dB (< {MIN_REPLAY_PSNR}): {truth} "
                              f"or the config {config.name!r} is not the shoot of {capture}")
        masks[c] = np.concatenate([m for _, m in got])
    return masks, worst


def crop_masks(masks: np.ndarray, box: tuple[int, int, int], size: int) -> np.ndarray:
    """(N, H, W) bool masks cropped to ``box`` (x0, y0, side) and resized to ``size``^2 like the
    dataset's frames (bilinear, then half coverage)."""
    from PIL import Image

    x0, y0, side = box
    out = np.empty((len(masks), size, size), bool)
    for i, m in enumerate(masks):
        crop = m[y0 : y0 + side, x0 : x0 + side]
        if side != size:
            im = Image.fromarray(crop.astype(np.float32)).resize((size, size), Image.BILINEAR)
            crop = np.asarray(im) >= 0.5
        out[i] = crop
    return out


def true_mattes(truth: Path, capture: Path, ds, ranges: list[tuple[str, slice]],
                config: str | None = None
                ) -> tuple[dict[tuple[str, str], tuple[int, np.ndarray]], float]:  # fmt: skip
    """((take, camera) -> (first frame, (N, size, size) bool masks), the replays' least PSNR)
    for the dataset ``ds``'s frame ``ranges``, replayed once and then read from
    ``<truth>/mattes/``; ``config`` names the shoot's config where the truth has no record."""
    from training.capture.dataset_stage import square_crop

    folder = CaptureFolder(capture)
    out, worst = {}, math.inf
    for take, sl in ranges:
        path = truth / MATTES_DIR / f"{take}_{sl.start}_{sl.stop}_{ds.size}.npz"
        if not path.is_file():
            synth, actor = shoot_config(truth, config)
            full, psnr = replay(truth, capture, synth, actor, take, sl)
            cropped = {c: crop_masks(full[c], square_crop(folder.cameras[c], ds.size)[0],
                                     ds.size) for c in ds.cameras}  # fmt: skip
            path.parent.mkdir(exist_ok=True)
            tmp = path.with_suffix(".partial.npz")
            np.savez_compressed(tmp, replay_psnr=np.float64(psnr),
                                **{c: np.packbits(m, axis=-1) for c, m in cropped.items()})
            tmp.replace(path)
        kept = np.load(path)
        worst = min(worst, float(kept["replay_psnr"]))
        for c in ds.cameras:
            out[take, c] = (sl.start, np.unpackbits(kept[c], axis=-1, count=ds.size).astype(bool))
    return out, worst
