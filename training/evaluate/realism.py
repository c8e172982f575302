"""The realism check's frames and figures: does a face model trained on real people take a
source for a face, and read its mouth? (``benchmarks/eval_realism.py`` is the command.)

Sources: an avatar bundle on the runtime path (``bundle_frames``) and the synthetic actor as
the capture's frontal camera sees it (``actor_frames``), each in four styles and four head
poses; ``summarise`` runs the detector (MediaPipe face mesh, ``training.capture.face_mesh``) and
reports detection, the face detector's score and the inner-lip aperture over the outer
eye-corner width. The references and the human range are in docs/realism.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

STYLES = ("neutral", "happy", "angry", "sad")
#: Offsets added to the head pose (rx pitch down +, ry yaw), radians, one per sentence in turn.
POSES = ((0.0, 0.0), (0.0, np.radians(15.0)), (0.0, -np.radians(15.0)), (np.radians(8.0), 0.0))
UPPER_INNER, LOWER_INNER, EYE_R, EYE_L = 13, 14, 33, 263
HUMAN_RANGE = (0.12, 0.17)
CLOSED_BELOW = 0.02
PP = 1  # avatar_runtime.text.visemes.VISEMES.index("PP")


@dataclass
class Frames:
    """Rendered frames of one source with what the check needs to know about each."""

    rgb: np.ndarray
    """(N, H, W, 3) uint8."""
    closure: np.ndarray
    """(N,) bool: the middle frame of a bilabial (PP) viseme run."""
    speech: np.ndarray
    """(N,) bool: a frame of an utterance (not the silence around it)."""
    style: np.ndarray
    """(N,) style names."""


def closures(visemes: np.ndarray) -> np.ndarray:
    """(T,) bool: the middle frame of each run of PP."""
    out = np.zeros(len(visemes), bool)
    t = 0
    while t < len(visemes):
        if visemes[t] != PP:
            t += 1
            continue
        end = t
        while end < len(visemes) and visemes[end] == PP:
            end += 1
        out[(t + end - 1) // 2] = True
        t = end
    return out


def _with_pose(pose: np.ndarray, k: int | np.ndarray) -> np.ndarray:
    """``pose`` (T, 6) with ``POSES[k]`` added (``k`` one index, or one per frame)."""
    pose = np.array(pose, np.float64)
    pose[:, :2] += np.asarray(POSES)[np.asarray(k) % len(POSES)]
    return pose


def over_grey(rgba: np.ndarray) -> np.ndarray:
    a = rgba[..., 3:].astype(np.float32) / 255.0
    return np.rint(rgba[..., :3] * a + 128.0 * (1.0 - a)).astype(np.uint8)


def bundle_frames(bundle: Path, seed: int, styles: tuple[str, ...] = STYLES,
                  sentences: int | None = None) -> Frames:
    """The bundle says the evaluation's six sentences (or the first ``sentences``) in each
    style, one pose per sentence."""
    from avatar_runtime.animation.animator import POSE
    from avatar_runtime.session.engine import Engine
    from training.evaluate.animation_eval import sentence_visemes

    said = sentence_visemes()[:sentences]
    rgb, clo, speech, style = [], [], [], []
    with Engine(bundle) as engine:
        missing = [s for s in styles if s not in engine.manifest.styles]
        if missing:
            raise SystemExit(f"{bundle} has no preset {', '.join(missing)}: the check speaks "
                             f"{', '.join(styles)}")
        rng = np.random.default_rng(seed)
        for name in styles:
            for k, v in enumerate(said):
                x = speak(engine, v, name, rng)
                x[:, -POSE:] = _with_pose(x[:, -POSE:], k)  # (rx, ry, rz, tx, ty, tz)
                rgb.append(over_grey(np.concatenate([engine.render(x[i:i + 64])
                                                     for i in range(0, len(x), 64)])))
                clo.append(closures(v))
                speech.append(v != 0)
                style += [name] * len(v)
    return Frames(np.concatenate(rgb), np.concatenate(clo), np.concatenate(speech),
                  np.array(style))


def speak(engine, visemes: np.ndarray, preset: str, rng: np.random.Generator) -> np.ndarray:
    """(T, 518) parameters of ``engine`` saying ``visemes`` in its preset ``preset``: the
    animator with a motion-bank draw from ``rng`` (where the bundle has a bank), as a session
    animates a whole utterance."""
    from avatar_runtime.session.utterance import StyleValue

    z = engine.z_style(StyleValue(preset=preset))
    motion = None if engine.motion is None else engine.motion.latents(z, len(visemes), rng)
    return engine.animator.whole(visemes, z, motion)


def actor_frames(seconds: float, seed: int, size: int,
                 styles: tuple[str, ...] = STYLES) -> Frames:
    """The synthetic actor performs one take per style (forced, intensity 1), as the capture's
    frontal camera sees it; the take's sentences cycle through the poses."""
    from avatar_runtime.text.frontend import TextFrontend
    from training.data.capture import CaptureRig
    from training.data.motion import perform_take
    from training.data.rig import frontal_camera
    from training.data.textures import TexturePainter
    from training.head.build import build_head

    head, atlas, _ = build_head()
    painter, frontend = TexturePainter(head, atlas), TextFrontend()
    name, cam = frontal_camera(size)
    n = round(seconds * 25)
    rgb, clo, speech, style = [], [], [], []
    with CaptureRig(head, atlas, {name: cam}, size=size, seed=seed) as rig:
        for k, (sty, ss) in enumerate(zip(styles, np.random.SeedSequence(seed).spawn(
                len(styles)), strict=True)):
            perf = perform_take(head, frontend, n, np.random.default_rng(ss),
                                force_style=(sty, 1.0))
            sentence = np.searchsorted(perf.sentence_starts, np.arange(n) / 25.0, "right")
            pose = _with_pose(perf.pose, sentence + k)
            for i in range(0, n, 64):
                sl = slice(i, min(i + 64, n))
                mouth, eyes = painter.paint_batch(perf.w[sl], perf.gaze[sl])
                rgb.append(rig.capture(perf.b[sl], pose[sl], mouth, eyes)[name][0])
            clo.append(closures(perf.visemes))
            speech.append(perf.visemes != 0)
            style += [sty] * n
    return Frames(np.concatenate(rgb), np.concatenate(clo), np.concatenate(speech),
                  np.array(style))


def photos() -> dict[str, np.ndarray]:
    import matplotlib.cbook as cbook
    import skimage.data
    from PIL import Image

    with cbook.get_sample_data("grace_hopper.jpg") as f, Image.open(f) as im:
        hopper = np.asarray(im.convert("RGB"))
    return {"astronaut": skimage.data.astronaut(), "grace_hopper": hopper}


def aperture_ratio(points: np.ndarray) -> np.ndarray:
    """(N, 478, 2) landmarks -> (N,) inner-lip aperture over the outer eye-corner width."""
    gap = np.linalg.norm(points[:, UPPER_INNER] - points[:, LOWER_INNER], axis=-1)
    eyes = np.linalg.norm(points[:, EYE_R] - points[:, EYE_L], axis=-1)
    return gap / eyes


def _pct(x: np.ndarray, q: float) -> float:
    """Percentile ``q`` of the found (not NaN) values of ``x``; NaN where none is."""
    x = x[~np.isnan(x)]
    return float(np.percentile(x, q)) if len(x) else float("nan")


def summarise(frames: Frames, detector) -> dict:
    """The check's figures for one source (NaN where no face was found to measure)."""
    found = detector.detect(frames.rgb)
    ok = found.found
    ratio = np.full(len(ok), np.nan)
    ratio[ok] = aperture_ratio(found.points[ok])
    closed = ratio[frames.closure & ok]
    out = {"frames": int(len(ok)), "detection": float(ok.mean()),
           "score_mean": float(found.score[ok].mean()) if ok.any() else 0.0,
           "score_p05": _pct(np.where(ok, found.score, np.nan), 5),
           "aperture_p95": _pct(ratio[frames.speech], 95),
           "closures": int(len(closed)), "closure_median": _pct(closed, 50),
           "closure_p90": _pct(closed, 90),
           "closed_share": float((closed < CLOSED_BELOW).mean()) if len(closed) else 0.0}
    out["by_style"] = {s: {"detection": float(ok[frames.style == s].mean()),
                           "aperture_p95": _pct(ratio[(frames.style == s) & frames.speech], 95),
                           "closure_median": _pct(ratio[(frames.style == s) & frames.closure],
                                                  50)}
                       for s in dict.fromkeys(frames.style)}
    return out
