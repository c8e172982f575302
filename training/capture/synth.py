"""``avatar synth --actor SEED|default``: a synthetic actor's shoot, written as a capture folder.

``default`` is the default actor (``DEFAULT_IDENTITY``, the face of ``avatars/default``): its
capture is what the default avatar is built from with ``avatar build``.

The same actor machinery as the dataset builder (``training.data.build``): hidden styles, a
script, per-frame motion, dynamic textures and the multi-view "real" render. What differs is
what comes out: what a person with cameras would have, in ``training.capture.format``.

* **Voice.** Every sentence is spoken by espeak-ng, and the motion follows espeak's timing
  (``spoken.py``); no sentence is cut at the take's end, so the transcript is what the audio
  says.
* **The shoot's imperfections**, per camera, from the seed:
  sensor noise (Gaussian read noise plus shot noise), an exposure offset and a slow exposure
  drift, a white-balance offset and a slow drift, and a calibration error in what
  ``cameras.json`` records (focal length, principal point, rotation and position).
* **Encoded.** Each camera's take is an H.264 MP4 (x264 crf 18, 4:2:0), the sound a 16-bit WAV
  at espeak's rate.
* **Truth apart.** The true cameras, head, identity, per-frame parameters, textures and the
  hidden style labels go to a separate truth folder (default ``<out>.truth``) that only the
  evaluation reads; ``avatar build`` is given the capture folder alone.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from avatar_runtime.render.camera import rotation_matrix
from training.capture.format import (
    AUDIO_STEM,
    BACKGROUNDS_DIR,
    CAMERAS_FILE,
    CAPTURE_FILE,
    SPEECH_DIR,
    TAKES_DIR,
    TRANSCRIPT_FILE,
    CameraCalibration,
    CamerasFile,
)
from training.capture.spoken import SpokenFrontend, take_audio
from training.data.build import PRESETS, SynthConfig
from training.data.capture import HAIR_STRAND, CaptureRig
from training.data.motion import perform_take
from training.data.rig import rig_cameras
from training.data.styles import STYLES
from training.data.textures import TexturePainter
from training.evaluate.hidden import write_hidden_styles
from training.head.atlas import DEFAULT_PALETTE
from training.head.identity import DEFAULT_IDENTITY, Identity

#: Frames per take where the dataset preset's takes are too short for whole sentences (used
#: when the config's takes are the preset's own).
TAKES = {"tiny": (125,)}
#: The default actor's random stream (the others use their seed): apart from every seed's.
DEFAULT_STREAM = 0x64656661
#: The speech takes' random stream, apart from the takes' (``synth_speech``).
SPEECH_STREAM = 0x53504348  # "SPCH"
#: The shoot's imperfections (module docstring): noise in grey levels, drifts as fractions.
READ_NOISE, SHOT_NOISE = 1.5, 0.12
EXPOSURE_SD, EXPOSURE_DRIFT = 0.05, 0.03
WB_SD, WB_DRIFT = 0.03, 0.01
CALIB_F_SD, CALIB_C_PX, CALIB_ROT_DEG, CALIB_T_M = 0.004, 0.6, 0.15, 0.0015
VIDEO_OPTIONS = {"crf": "18", "preset": "veryfast"}
#: The shoot's config and actor, in the truth folder (``true_mattes`` replays the shoot).
SHOOT_FILE = "shoot.json"


class Shoot:
    """Per-camera imperfections of one shoot, deterministic per (seed, camera)."""

    def __init__(self, cameras: list[str], seed: int, n_frames_max: int, fps: int) -> None:
        self._seed, self._index = seed, {c: k for k, c in enumerate(cameras)}
        self._rng = {c: np.random.default_rng([seed, 0x53484f54, k])  # "SHOT"
                     for c, k in self._index.items()}  # fmt: skip
        self._gain: dict[str, np.ndarray] = {}
        for c, rng in self._rng.items():
            n = n_frames_max
            exposure = np.exp(rng.normal(0, EXPOSURE_SD) + EXPOSURE_DRIFT * _drift(rng, n, fps))
            wb = 1.0 + rng.normal(0, WB_SD, 3)[None] + WB_DRIFT * _drift(rng, n, fps, 3)
            self._gain[c] = (exposure[:, None] * wb).astype(np.float32)  # (T, 3)

    def expose(self, camera: str, frames: np.ndarray, start: int, *,
               noise: bool = True) -> np.ndarray:  # fmt: skip
        """Frames ``start..`` of one camera through its exposure, white balance and noise
        (``noise`` False: without the noise, which draws from the camera's stream)."""
        gain = self._gain[camera][start : start + len(frames)]
        x = frames.astype(np.float32) * gain[:, None, None, :]
        if noise:
            sd = np.sqrt(READ_NOISE**2 + SHOT_NOISE**2 * np.maximum(x, 0.0))
            x += sd * self._rng[camera].standard_normal(x.shape, dtype=np.float32)
        return np.clip(np.rint(x), 0, 255).astype(np.uint8)

    def recorded(self, camera: str, cam) -> CameraCalibration:
        """What calibration recorded for ``camera``: the true one plus a small error."""
        rng = np.random.default_rng([self._seed, 0x43414c, self._index[camera]])  # "CAL"
        f = 1.0 + rng.normal(0, CALIB_F_SD)
        dc = rng.normal(0, CALIB_C_PX * cam.width / 256, 2)
        err = rotation_matrix(np.radians(rng.normal(0, CALIB_ROT_DEG, 3)))
        noisy = replace(cam, fx=cam.fx * f, fy=cam.fy * f, cx=cam.cx + dc[0], cy=cam.cy + dc[1],
                        rotation=err @ cam.rotation,
                        translation=cam.translation + rng.normal(0, CALIB_T_M, 3))  # fmt: skip
        return CameraCalibration.from_camera(noisy)



def _drift(rng: np.random.Generator, n: int, fps: int, k: int = 1) -> np.ndarray:
    """(n,) or (n, k) slow noise of unit sd: three sinusoids per channel, periods 4-20 s."""
    t = np.arange(n)[:, None, None] / fps  # (n, 1, 1)
    period = rng.uniform(4.0, 20.0, (1, k, 3))
    phase = rng.uniform(0.0, 2 * np.pi, (1, k, 3))
    d = np.sin(2 * np.pi * t / period + phase).sum(axis=2) * np.sqrt(2 / 3)  # (n, k)
    return d[:, 0] if k == 1 else d


@dataclass(frozen=True)
class ShootSetup:
    """What a shoot of one actor in one config is made of: the same for its replay
    (``true_mattes``) as for the shoot."""

    identity: Identity
    stream: int
    head: Any
    atlas: np.ndarray
    painter: TexturePainter
    cameras: dict[str, Any]
    takes: tuple[int, ...]
    shoot: Shoot
    hair: np.ndarray


def shoot_setup(config: SynthConfig, actor: int | None) -> ShootSetup:
    """Actor ``actor``'s (None: the default's) head, painter, cameras, takes, imperfections and
    hair strands in ``config``, all from the seeds."""
    from training.head.build import build_head

    identity = DEFAULT_IDENTITY if actor is None else Identity.from_seed(actor)
    stream = DEFAULT_STREAM if actor is None else actor
    head, atlas, _ = build_head(identity)
    cameras = rig_cameras(config.rig, config.size)
    if config.cameras is not None:
        cameras = {k: cameras[k] for k in config.cameras}
    preset = PRESETS.get(config.name)
    takes = TAKES.get(config.name, config.takes) if preset and config.takes == preset.takes \
        else config.takes  # fmt: skip
    shoot = Shoot(list(cameras), config.seed * 1000 + stream, max(takes), config.fps)
    hair = np.asarray(identity.palette.hair) * (HAIR_STRAND / np.asarray(DEFAULT_PALETTE.hair))
    return ShootSetup(identity, stream, head, atlas, TexturePainter(head, atlas, identity.palette),
                      cameras, takes, shoot, hair)  # fmt: skip


def synth_capture(
    config: SynthConfig, actor: int | None, out: str | Path, *, truth: str | Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Write actor ``actor``'s shoot as a capture folder ``out`` and its truth apart
    (``actor`` None: the default actor).

    Returns:
        A summary: paths, takes and frames, the identity and the build time.
    """
    from training.head.build import write_head

    t0 = time.perf_counter()
    out = Path(out)
    truth = Path(truth) if truth is not None else out.with_name(out.name + ".truth")
    for d in (out, truth):
        if d.exists() and any(d.iterdir()):
            raise FileExistsError(f"{d} is not empty; choose a new output directory")
    setup = shoot_setup(config, actor)
    identity, head, atlas, cameras, shoot = (setup.identity, setup.head, setup.atlas,
                                             setup.cameras, setup.shoot)  # fmt: skip
    frontend = SpokenFrontend()
    seeds = np.random.SeedSequence([config.seed, setup.stream]).spawn(len(setup.takes))

    (out / BACKGROUNDS_DIR).mkdir(parents=True, exist_ok=True)
    truth.mkdir(parents=True, exist_ok=True)
    _write_json(out / CAPTURE_FILE, {"format": "avatar-capture", "format_version": 1,
                                     "fps": config.fps,
                                     "name": "default" if actor is None else f"actor{actor}"})
    recorded = CamerasFile(cameras={c: shoot.recorded(c, cam) for c, cam in cameras.items()})
    _write_json(out / CAMERAS_FILE, recorded.model_dump())
    true = CamerasFile(cameras={c: CameraCalibration.from_camera(v) for c, v in cameras.items()})
    _write_json(truth / CAMERAS_FILE, true.model_dump())
    _write_json(truth / "identity.json", identity.describe())
    write_head(truth, identity)
    _write_json(truth / SHOOT_FILE, {"config": config.name, "seed": config.seed, "actor": actor})
    from PIL import Image
    from tqdm import tqdm

    bar = tqdm(total=sum(setup.takes), unit="frame", desc="shoot", disable=not progress)
    with CaptureRig(head, atlas, cameras, size=config.size, seed=config.seed, detail=config.detail,
                    hair=setup.hair) as rig:  # fmt: skip
        for c, plate in rig.backgrounds.items():
            Image.fromarray(shoot.expose(c, plate[None], 0)[0]).save(out / BACKGROUNDS_DIR /
                                                                     f"{c}.png")  # fmt: skip
        summary_takes = [
            _shoot_take(rig, shoot, (head, setup.painter, frontend), config, n, seq,
                        out / TAKES_DIR, truth / TAKES_DIR, f"take{k + 1}", bar,
                        whole_sentences=True)
            for k, (n, seq) in enumerate(zip(setup.takes, seeds, strict=True))]  # fmt: skip
    bar.close()
    return {"capture": str(out), "truth": str(truth), "actor": actor, "takes": summary_takes,
            "identity": identity.describe(),
            "build_seconds": round(time.perf_counter() - t0, 1)}  # fmt: skip


def synth_speech(config: SynthConfig, actor: int | None, out: str | Path, takes: tuple[int, ...],
                 cameras: tuple[str, ...] = ("cam1",), *, truth: str | Path | None = None,
                 progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Add ``len(takes)`` speech takes to actor ``actor``'s capture folder ``out`` (written by
    ``synth_capture`` with the same config): more of the actor speaking, filmed by ``cameras``
    alone (default the front camera: a webcam), for the animation model (``format.SPEECH_DIR``).

    They are numbered on from the folder's last speech take, and speech take k is the same
    whether it was shot alone or with others: its performance and the shoot's imperfections come
    from its own random stream (the studio, rig and voice are the takes'; the sentences, styles,
    motion and the sensor's drifts are new). A take is moved into ``speech/`` only once it is
    whole, so an interrupted shoot leaves the folder valid. The truth goes to
    ``<truth>/speech/<take>/`` without the texture arrays (they would be gigabytes), and the
    hidden styles beside the takes'.
    """
    import shutil

    from tqdm import tqdm

    t0 = time.perf_counter()
    out = Path(out)
    truth = Path(truth) if truth is not None else out.with_name(out.name + ".truth")
    name = "default" if actor is None else f"actor{actor}"
    meta = json.loads((out / CAPTURE_FILE).read_text()) if (out / CAPTURE_FILE).is_file() else {}
    if meta.get("name") != name or meta.get("fps") != config.fps:
        raise FileNotFoundError(f"{out} is not {name}'s capture at {config.fps} fps (synth the "
                                "capture first, with the same --actor and --config)")
    setup = shoot_setup(config, actor)
    head, atlas, stream = setup.head, setup.atlas, setup.stream
    rig_all = rig_cameras(config.rig, config.size)
    unknown = sorted(set(cameras) - set(rig_all))
    if unknown or not cameras:
        raise ValueError(f"speech cameras {list(cameras)}: the rig has {', '.join(rig_all)}")
    shot = [p.name.removeprefix("speech") for p in (out / SPEECH_DIR).glob("speech*")]
    first = max((int(k) for k in shot if k.isdigit()), default=0)
    partial = out / ".speech-partial"
    shutil.rmtree(partial, ignore_errors=True)
    actor_parts = (head, setup.painter, SpokenFrontend())
    bar = tqdm(total=sum(takes), unit="frame", desc="speech", disable=not progress)
    summary = []
    with CaptureRig(head, atlas, {c: rig_all[c] for c in cameras}, size=config.size,
                    seed=config.seed, detail=config.detail, hair=setup.hair) as rig:  # fmt: skip
        for k, n in enumerate(takes, start=first + 1):
            seq = np.random.SeedSequence([config.seed, stream, SPEECH_STREAM, k])
            shoot = Shoot(list(cameras), int(seq.generate_state(1)[0]), n, config.fps)
            shutil.rmtree(truth / SPEECH_DIR / f"speech{k}", ignore_errors=True)
            summary.append(_shoot_take(rig, shoot, actor_parts, config, n, seq, partial,
                                       truth / SPEECH_DIR, f"speech{k}", bar, textures=False))
            (out / SPEECH_DIR).mkdir(exist_ok=True)
            (partial / f"speech{k}").rename(out / SPEECH_DIR / f"speech{k}")
    bar.close()
    shutil.rmtree(partial, ignore_errors=True)
    return {"capture": str(out), "truth": str(truth), "speech": summary,
            "cameras": list(cameras), "build_seconds": round(time.perf_counter() - t0, 1)}


def _shoot_take(rig, shoot: Shoot, actor_parts, config: SynthConfig, n: int, seq, takes_dir: Path,
                truth_dir: Path, name: str, bar, *, whole_sentences: bool = True,
                textures: bool = True) -> dict[str, Any]:  # fmt: skip
    """Perform, voice, film and encode one take into ``takes_dir/name``, its truth into
    ``truth_dir/name`` (the hidden styles beside the shoot's)."""
    from avatar_runtime.audio.tts import Speech, write_wav
    from avatar_runtime.media import open_writer

    head, painter, frontend = actor_parts
    frontend.reset()
    perf = perform_take(head, frontend, n, np.random.default_rng(seq), fps=config.fps,
                        whole_sentences=whole_sentences)  # fmt: skip
    take_dir = takes_dir / name
    take_dir.mkdir(parents=True)
    pcm = take_audio(frontend.kept(perf.sentences), perf.sentence_starts, n / config.fps,
                     frontend.sample_rate_hz)  # fmt: skip
    write_wav(take_dir / f"{AUDIO_STEM}.wav",
              Speech(pcm, frontend.sample_rate_hz, [], len(pcm) / frontend.sample_rate_hz))
    (take_dir / TRANSCRIPT_FILE).write_text(" ".join(perf.sentences) + "\n", encoding="utf-8")
    writers = {c: open_writer(take_dir / f"{c}.mp4", size=(config.size, config.size),
                              fps=config.fps, codec="h264", options=VIDEO_OPTIONS)
               for c in rig.cameras}  # fmt: skip
    mouths, eyes_all = [], []
    try:
        for s in range(0, n, config.chunk):
            sl = slice(s, min(s + config.chunk, n))
            mouth, eyes = painter.paint_batch(perf.w[sl], perf.gaze[sl])
            for c, (frames, _) in rig.capture(perf.b[sl], perf.pose[sl], mouth, eyes).items():
                shot = shoot.expose(c, frames, s)
                alpha = np.full(shot.shape[:3] + (1,), 255, np.uint8)
                writers[c].write(np.concatenate([shot, alpha], axis=-1))
            if textures:
                mouths.append(mouth[..., :3])
                eyes_all.append(eyes[..., :3])
            bar.update(sl.stop - sl.start)
    except BaseException:
        for w in writers.values():
            w.abort()
        raise
    for w in writers.values():
        w.close()
    _write_truth_take(truth_dir / name, perf, np.concatenate(mouths) if textures else None,
                      np.concatenate(eyes_all) if textures else None)  # fmt: skip
    return {"name": name, "n_frames": n, "sentences": len(perf.sentences)}


def _write_truth_take(d: Path, perf, mouth: np.ndarray | None, eyes: np.ndarray | None) -> None:
    d.mkdir(parents=True)
    np.savez(d / "params.npz", pose=perf.pose, b=perf.b, w=perf.w, gaze=perf.gaze,
             visemes=perf.visemes)  # fmt: skip
    _write_json(d / "phonemes.json", {
        "sentences": perf.sentences, "sentence_starts_s": perf.sentence_starts,
        "phonemes": [{"phoneme": p.phoneme, "start_s": p.start_s, "end_s": p.end_s}
                     for p in perf.phonemes]})  # fmt: skip
    if mouth is not None:
        np.save(d / "mouth.npy", mouth, allow_pickle=False)
        np.save(d / "eyes.npy", eyes, allow_pickle=False)
    write_hidden_styles(d.parents[1], d.name, labels=perf.style.labels,
                        intensity=perf.style.intensity, styles=STYLES,
                        modulation=perf.modulation)  # fmt: skip


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
