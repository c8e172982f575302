"""Offline writers for rendered avatar frames: WebM with alpha, MP4 over a colour, PNG sequences.

The renderer gives uint8 (H, W, 4) RGBA with straight (not premultiplied) alpha; these writers
store it for people and tools rather than for the live stream (that is ``encode/``). The output
kind follows the path:

===========================  ==============================================================
``clip.webm``                VP8 (default) or VP9, ``yuva420p`` (alpha kept); Opus 48 kHz audio
``clip.mp4``                 H.264 (libx264, ``yuv420p``) of the frames composited over a solid
                             background colour; AAC 48 kHz audio; ``+faststart``
``frames/`` (no suffix)      ``frame_000000.png``, ... RGBA, and ``audio.wav`` (16-bit mono, the
                             input rate) beside them
===========================  ==============================================================

Audio is int16 mono PCM at ``audio_rate_hz`` (espeak gives 22050). Audio sample 0 and video frame
0 are both at time 0, so the tracks stay aligned the way the renderer produced them.

Encoder settings (``benchmarks/bench_encode.py`` on the 2-core dev box, 100 frames of a textured
disc; ms per frame at 256 / 512 px over two runs, which differed by up to 40 %; PSNR over grey):
libvpx and x264 are pinned to ``threads=1``, because on a shared 2-core host libvpx's default
threading was 50-100x slower (FEASIBILITY §4). Offline files use constant quality rather than
the live stream's ``deadline=realtime`` CBR:

- VP8 ``good cpu-used=4 crf=10`` (the default): 3.1 / 7-10 ms, 460 / 1130 kb/s, 43.7 dB; the
  live settings take 2 / 4.4-6.6 ms but 2.1x the bytes for +1 dB at 256 px, 1.4x for -1 dB at
  512 px.
- VP9 ``good cpu-used=5 crf=30``: 14 / 27-30 ms, about half VP8's bytes at ~1 dB less; well
  inside a 40 ms frame offline, but 4x VP8's time, so it is opt-in.
- x264 ``preset=medium crf=18``: 4.4-5.8 / 15-20 ms, 205 / 590 kb/s, 41-42 dB (``veryfast``:
  2.8 / 11-13 ms, 1 dB less).
- PNG zlib ``compress_level=1``: 7 / 28-30 ms against 29-32 / 114-129 ms for Pillow's 6, for
  files within 2 % of each other on the benchmark's grainy frames (grain does not compress).

Container files are written to a hidden ``.<name>.partial`` beside the target and renamed on a
clean close, so a crash never leaves a truncated file under the real name.
"""

from __future__ import annotations

import os
import shutil
import wave
from collections.abc import Mapping
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
from PIL import Image

from avatar_runtime.errors import ParameterError
from avatar_runtime.media.base import FrameWriter, check_colour, composite_over

ACCEPTED = ("'.webm' (VP8/VP9 with alpha), '.mp4' (H.264 over a background colour) or a "
            "directory path without suffix (PNG sequence with alpha)")

#: codec name -> (libav encoder, default options); "pix_fmt" is taken out and set on the stream.
VIDEO_CODECS: dict[str, tuple[str, dict[str, str]]] = {
    # VP8 alpha needs auto-alt-ref=0 (altref frames cannot carry the alpha plane); lag 0 keeps
    # memory flat, and look-ahead bought nothing without altref frames. b is the crf ceiling.
    "vp8": ("libvpx", {"pix_fmt": "yuva420p", "deadline": "good", "cpu-used": "4", "crf": "10",
                       "b": "2M", "auto-alt-ref": "0", "lag-in-frames": "0", "threads": "1"}),
    "vp9": ("libvpx-vp9", {"pix_fmt": "yuva420p", "deadline": "good", "cpu-used": "5",
                           "crf": "30", "b": "2M", "lag-in-frames": "0", "threads": "1",
                           "row-mt": "0"}),
    # threads=1: frame threads only add delay and contention at avatar sizes on 2 cores.
    "h264": ("libx264", {"pix_fmt": "yuv420p", "preset": "medium", "crf": "18", "threads": "1"}),
}
#: output kind -> (muxer, accepted codecs, default codec, audio encoder, its sample format,
#: frame size, bit rate). Opus takes only 8/12/16/24/48 kHz, not espeak's 22050, so both tracks
#: are resampled to 48 kHz (Opus's native rate, and the usual one in MP4).
CONTAINERS = {
    "webm": ("webm", ("vp8", "vp9"), "vp8", "libopus", "s16", 960, 48_000),
    "mp4": ("mp4", ("h264",), "h264", "aac", "fltp", 1024, 96_000),
}
AUDIO_RATE_HZ = 48_000
PNG_PATTERN = "frame_{:06d}.png"
WAV_NAME = "audio.wav"


def output_kind(path: str | os.PathLike[str]) -> str:
    """``"webm"``, ``"mp4"`` or ``"png"`` (a directory path: no suffix, or a trailing slash).

    Raises:
        ParameterError: any other suffix; the message names the accepted kinds.
    """
    text = os.fspath(path)
    suffix = Path(text).suffix.lower()
    if text.endswith(("/", os.sep)) or not suffix:
        return "png"
    if suffix[1:] in CONTAINERS:
        return suffix[1:]
    raise ParameterError(f"cannot write {text!r}: the output must be {ACCEPTED}")


class _ContainerWriter(FrameWriter):
    """WebM or MP4 through PyAV, written to a ``.partial`` file and renamed on close."""

    def __init__(self, path: Path, kind: str, fps: int, size: tuple[int, int] | None,
                 audio_rate_hz: int | None, codec: str, options: Mapping[str, str | None],
                 background: tuple[int, int, int]) -> None:
        super().__init__(path, kind, fps, size, audio_rate_hz)
        muxer, _, _, audio_codec, audio_fmt, audio_frame, audio_bps = CONTAINERS[kind]
        encoder, defaults = VIDEO_CODECS[codec]
        opts = {k: v for k, v in {**defaults, **options}.items() if v is not None}
        self.codec = codec
        self._background = check_colour(background)
        self._partial = path.with_name(f".{path.name}.partial")
        container_opts = {"movflags": "+faststart"} if kind == "mp4" else {}
        self._out = av.open(str(self._partial), "w", format=muxer, options=container_opts)
        try:
            self._video = self._out.add_stream(encoder, rate=fps)
            self._video.pix_fmt = opts.pop("pix_fmt", defaults["pix_fmt"])
            self._video.codec_context.options = opts
            if kind == "mp4":
                # swscale turns RGB into YUV with the BT.601 matrix, limited range; tag it so
                # players do not guess BT.709 (libvpx tags its streams BT.601 by itself).
                self._video.codec_context.colorspace = 6  # AVCOL_SPC_SMPTE170M
                self._video.codec_context.color_range = 1  # AVCOL_RANGE_MPEG
            self._audio = self._resampler = None
            if audio_rate_hz is not None:
                self._audio = self._out.add_stream(audio_codec, rate=AUDIO_RATE_HZ)
                self._audio.layout = "mono"
                self._audio.bit_rate = audio_bps
                self._resampler = av.AudioResampler(format=audio_fmt, layout="mono",
                                                    rate=AUDIO_RATE_HZ, frame_size=audio_frame)
        except BaseException:
            self._discard()
            raise
        # Audio written before the frame size is known waits here: the header needs the video.
        self._pending: list[av.Packet] | None = []
        if size is not None:
            self._start_video()

    def _start_video(self) -> None:
        self._video.width, self._video.height = self.size
        pending, self._pending = self._pending, None
        self._out.mux(pending or [])

    def _write_frames(self, batch: np.ndarray) -> None:
        rgb_only = self.kind == "mp4"
        frames = composite_over(batch, self._background) if rgb_only else batch
        for i, pixels in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(pixels),
                                               format="rgb24" if rgb_only else "rgba")
            frame.pts = self.frames_written + i
            frame.time_base = Fraction(1, self.fps)
            self._out.mux(self._video.encode(frame))

    def _write_audio(self, pcm: np.ndarray) -> None:
        frame = av.AudioFrame.from_ndarray(pcm[None], format="s16", layout="mono")
        frame.sample_rate = self.audio_rate_hz
        frame.pts = self.audio_samples_written  # sample 0 at t = 0, like video frame 0
        frame.time_base = Fraction(1, self.audio_rate_hz)
        self._encode_audio(self._resampler.resample(frame))

    def _encode_audio(self, frames: list[av.AudioFrame]) -> None:
        packets = [p for f in frames for p in self._audio.encode(f)]
        if self._pending is not None:
            self._pending.extend(packets)
        else:
            self._out.mux(packets)

    def _finish(self) -> None:
        self._out.mux(self._video.encode(None))
        if self._audio is not None:
            self._encode_audio(self._resampler.resample(None))
            self._out.mux(self._audio.encode(None))
        self._out.close()
        os.replace(self._partial, self.path)

    def _discard(self) -> None:
        try:
            self._out.close()
        except Exception:  # the output is being thrown away; the first error is what counts
            pass
        self._partial.unlink(missing_ok=True)


class _PngWriter(FrameWriter):
    """A directory of RGBA PNGs (Pillow) and a 16-bit mono ``audio.wav`` (stdlib ``wave``)."""

    def __init__(self, path: Path, fps: int, size: tuple[int, int] | None,
                 audio_rate_hz: int | None, compress_level: int) -> None:
        super().__init__(path, "png", fps, size, audio_rate_hz)
        self._created = not path.exists()
        path.mkdir(parents=True, exist_ok=True)
        self._compress_level = compress_level
        self._wav: wave.Wave_write | None = None

    def _write_frames(self, batch: np.ndarray) -> None:
        for i, pixels in enumerate(batch):
            name = PNG_PATTERN.format(self.frames_written + i)
            Image.fromarray(pixels, "RGBA").save(self.path / name,
                                                 compress_level=self._compress_level)

    def _write_audio(self, pcm: np.ndarray) -> None:
        if self._wav is None:
            self._wav = wave.open(str(self.path / WAV_NAME), "wb")
            self._wav.setnchannels(1)
            self._wav.setsampwidth(2)
            self._wav.setframerate(self.audio_rate_hz)
        self._wav.writeframes(pcm.astype("<i2").tobytes())

    def _finish(self) -> None:
        if self._wav is not None:
            self._wav.close()

    def _discard(self) -> None:
        if self._wav is not None:
            self._wav.close()
        if self._created:
            shutil.rmtree(self.path, ignore_errors=True)
        else:
            _remove_png_outputs(self.path)


def _remove_png_outputs(directory: Path) -> None:
    """Removes the names a PNG writer owns (frames and audio.wav), nothing else."""
    for p in directory.glob("frame_*.png"):
        p.unlink()
    (directory / WAV_NAME).unlink(missing_ok=True)


def open_writer(path: str | os.PathLike[str], *, size: tuple[int, int] | None = None,
                fps: int = 25, codec: str | None = None,
                background: tuple[int, int, int] = (255, 255, 255),
                audio_rate_hz: int | None = None, options: Mapping[str, str | None] | None = None,
                overwrite: bool = False) -> FrameWriter:
    """Opens a writer whose kind follows ``path`` (see the module docstring).

    Args:
        path: ``*.webm``, ``*.mp4``, or a directory (no suffix or a trailing slash) for PNGs.
        size: ``(width, height)``, both even; ``None`` takes the first frame's.
        fps: frames per second, a positive int.
        codec: ``"vp8"`` (default) or ``"vp9"`` for WebM, ``"h264"`` for MP4; ``None`` for PNG.
        background: the colour MP4 frames are composited over (alpha cannot be stored there).
        audio_rate_hz: the sample rate of the PCM given to ``write_audio``; ``None``: no audio
            track (it must be declared before the file header is written).
        options: FFmpeg encoder options merged over the defaults in ``VIDEO_CODECS`` (a value
            of ``None`` drops a default; FFmpeg ignores unknown keys); for PNG, only
            ``compress_level`` (zlib 0-9, default 1: ~4x faster than 6, files about as large).
        overwrite: replace an existing file, or the frames and audio.wav of a non-empty
            directory (other files in it are left alone).

    Raises:
        ParameterError: an unknown output kind or codec, an existing output without
            ``overwrite``, odd or non-positive sizes, or a bad fps / rate / colour.
    """
    kind = output_kind(path)
    out = Path(path)
    if isinstance(fps, bool) or not isinstance(fps, int) or fps <= 0:
        raise ParameterError(f"fps is a positive int, got {fps!r}")
    if audio_rate_hz is not None and (not isinstance(audio_rate_hz, int) or audio_rate_hz <= 0):
        raise ParameterError(f"audio_rate_hz is a positive int, got {audio_rate_hz!r}")
    if size is not None:
        w, h = size
        if w <= 0 or h <= 0 or w % 2 or h % 2:
            raise ParameterError(f"frame sides must be even and > 0 (4:2:0 video), got {w}x{h}")
        size = (int(w), int(h))
    check_colour(background)
    opts = dict(options or {})
    if kind == "png":
        if codec is not None:
            raise ParameterError(f"a PNG sequence takes no codec, got {codec!r}")
        if out.exists() and not out.is_dir():
            raise ParameterError(f"{out} exists and is not a directory")
        if out.is_dir() and any(out.iterdir()):
            if not overwrite:
                raise ParameterError(f"{out} is not empty; pass overwrite=True to replace its "
                                     "frames")
            _remove_png_outputs(out)
        level = int(opts.pop("compress_level", 1))
        if opts:
            raise ParameterError(f"a PNG sequence takes only compress_level, got {sorted(opts)}")
        return _PngWriter(out, fps, size, audio_rate_hz, level)
    _, codecs, default, *_ = CONTAINERS[kind]
    codec = default if codec is None else codec.lower()
    if codec not in codecs:
        raise ParameterError(f"a .{kind} file takes codec {' or '.join(codecs)}, got {codec!r}")
    if out.is_dir():
        raise ParameterError(f"{out} is a directory; a .{kind} output is a file")
    if out.exists() and not overwrite:
        raise ParameterError(f"{out} exists; pass overwrite=True to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    return _ContainerWriter(out, kind, fps, size, audio_rate_hz, codec, opts, background)


def write_video(path: str | os.PathLike[str], frames: np.ndarray, *, fps: int = 25,
                audio: np.ndarray | None = None, audio_rate_hz: int | None = None,
                **kwargs: object) -> Path:
    """Writes a whole clip in one call: ``frames`` (N, H, W, 4) and optional int16 mono audio.

    ``kwargs`` go to :func:`open_writer` (``codec``, ``background``, ``options``, ``overwrite``).

    Returns:
        The output path.
    """
    if (audio is None) != (audio_rate_hz is None):
        raise ParameterError("give both audio and audio_rate_hz, or neither")
    with open_writer(path, fps=fps, audio_rate_hz=audio_rate_hz, **kwargs) as writer:
        writer.write(frames)
        if audio is not None:
            writer.write_audio(audio)
    return writer.path
