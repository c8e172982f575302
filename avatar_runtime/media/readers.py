"""Readers for what ``writers.py`` writes: WebM with its alpha, MP4, PNG sequences (+ audio).

Tests and tools use them to check a render. The one subtlety is WebM alpha: FFmpeg's native
``vp8`` / ``vp9`` decoders, which ``container.decode()`` picks, silently drop the alpha plane that
travels in the Matroska BlockAdditional side data. Only the libvpx decoders read it, so the video
packets are fed to ``CodecContext.create("libvpx" | "libvpx-vp9")`` by hand (FEASIBILITY §4).
"""

from __future__ import annotations

import os
import re
import wave
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import av
import numpy as np
from PIL import Image

from avatar_runtime.errors import ParameterError
from avatar_runtime.media.writers import WAV_NAME

#: native decoder name -> the libvpx decoder that keeps the alpha plane.
ALPHA_DECODERS = {"vp8": "libvpx", "vp9": "libvpx-vp9"}
_FRAME_NAME = re.compile(r"frame_(\d+)\.png")


@dataclass(frozen=True, slots=True)
class AudioTrack:
    """A decoded audio track, downmixed to mono int16 at its own rate."""

    codec: str
    """Decoder name: ``"opus"``, ``"aac"``, or ``"pcm_s16le"`` for a PNG sequence's WAV."""
    sample_rate_hz: int
    pcm: np.ndarray
    """int16 (samples,), mono."""
    start_s: float
    """Time of the first decoded sample (0 when aligned with video frame 0)."""

    @property
    def duration_s(self) -> float:
        """Decoded length in seconds (codec padding included, at most one codec frame)."""
        return len(self.pcm) / self.sample_rate_hz


class Clip(NamedTuple):
    """What a reader returns; it unpacks as ``frames, fps, audio = read_video(path)``."""

    frames: np.ndarray
    """uint8 (N, H, W, 4) straight-alpha RGBA (alpha 255 for MP4)."""
    fps: float | None
    """Frame rate from the container; ``None`` for PNG sequences, which do not store one."""
    audio: AudioTrack | None


def read_video(path: str | os.PathLike[str]) -> Clip:
    """Decodes a WebM (alpha kept), an MP4, or any file PyAV reads, into a :class:`Clip`.

    A directory is read with :func:`read_png_sequence`.

    Raises:
        ParameterError: the path does not exist or has no video stream.
    """
    path = Path(path)
    if path.is_dir():
        return read_png_sequence(path)
    if not path.is_file():
        raise ParameterError(f"{path} does not exist")
    with av.open(str(path)) as container:
        if not container.streams.video:
            raise ParameterError(f"{path} has no video stream")
        vs = container.streams.video[0]
        as_ = container.streams.audio[0] if container.streams.audio else None
        alpha = vs.codec_context.name in ALPHA_DECODERS
        vdec = av.CodecContext.create(ALPHA_DECODERS[vs.codec_context.name], "r") if alpha else None
        video: list[np.ndarray] = []
        audio: list[av.AudioFrame] = []
        for packet in container.demux([s for s in (vs, as_) if s is not None]):
            if packet.stream is vs:
                # demux() ends each stream with an empty flush packet; a codec context that has
                # been flushed raises EOFError on the next decode (FEASIBILITY §4 gotcha).
                try:
                    frames = vdec.decode(packet) if vdec is not None else packet.decode()
                except EOFError:
                    frames = []
                fmt = "rgba" if alpha else "rgb24"
                video.extend(f.to_ndarray(format=fmt) for f in frames)
            else:
                audio.extend(packet.decode())
        fps = float(vs.average_rate) if vs.average_rate else None
        track = _audio_track(as_.codec_context.name, audio) if as_ is not None and audio else None
    if not video:
        raise ParameterError(f"{path} has no decodable video frames")
    frames = np.stack(video)
    if frames.shape[-1] == 3:
        frames = np.concatenate([frames, np.full(frames.shape[:-1] + (1,), 255, np.uint8)], -1)
    return Clip(frames, fps, track)


def _audio_track(codec: str, frames: list[av.AudioFrame]) -> AudioTrack:
    rate = frames[0].sample_rate
    resampler = av.AudioResampler(format="s16", layout="mono", rate=rate)
    chunks = [r.to_ndarray().reshape(-1) for f in frames for r in resampler.resample(f)]
    chunks += [r.to_ndarray().reshape(-1) for r in resampler.resample(None)]
    start = frames[0].time if frames[0].time is not None else 0.0
    return AudioTrack(codec, rate, np.concatenate(chunks).astype(np.int16), float(start))


def read_png_sequence(path: str | os.PathLike[str]) -> Clip:
    """Reads ``frame_*.png`` in frame-number order (as RGBA) and ``audio.wav`` if present.

    Raises:
        ParameterError: not a directory, no frames, frames of different sizes, or a gap in
            the numbering (a missing frame would shift everything after it in time).
    """
    path = Path(path)
    if not path.is_dir():
        raise ParameterError(f"{path} is not a directory")
    numbered = sorted((int(m.group(1)), p) for p in path.iterdir()
                      if (m := _FRAME_NAME.fullmatch(p.name)))
    if not numbered:
        raise ParameterError(f"{path} has no frame_*.png files")
    if [n for n, _ in numbered] != list(range(len(numbered))):
        raise ParameterError(f"{path}: frame numbers are not 0..{len(numbered) - 1}")
    frames = []
    for _, p in numbered:
        with Image.open(p) as im:
            frames.append(np.asarray(im.convert("RGBA")))
    if len({f.shape for f in frames}) != 1:
        raise ParameterError(f"{path}: frames differ in size")
    track = None
    if (path / WAV_NAME).is_file():
        with wave.open(str(path / WAV_NAME), "rb") as wav:
            if wav.getsampwidth() != 2:
                raise ParameterError(f"{path / WAV_NAME} is not 16-bit PCM")
            pcm = np.frombuffer(wav.readframes(wav.getnframes()), "<i2")
            pcm = pcm.reshape(-1, wav.getnchannels()).mean(axis=1).round().astype(np.int16)
            track = AudioTrack("pcm_s16le", wav.getframerate(), pcm, 0.0)
    return Clip(np.stack(frames), None, track)
