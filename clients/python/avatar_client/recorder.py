"""Record a stream to disk with PyAV: a WebM (VP8 with alpha, Opus speech) or a PNG folder.

``Recorder`` takes packets as they arrive; video frames are encoded at once, the audio is laid on
the video timeline by pts (a chunk with pts k starts with frame k) and encoded at the end.
Needs only PyAV (no numpy, no Pillow): frames go in with ``VideoFrame.from_bytes``.
"""

from __future__ import annotations

import wave
from fractions import Fraction
from pathlib import Path

import av

from clients.python.avatar_client.wire import RGBA, Packet

OPUS_RATE = 48_000


class Recorder:
    """Write the video (and audio) packets of a stream to ``path``.

    Args:
        path: ``*.webm``, or a directory for ``frame_000000.png``... and ``audio.wav``.
        fps: the stream's frame rate (``ready["fps"]``).
        audio: whether audio packets will come (a WebM's tracks are fixed before the first).
    """

    def __init__(self, path: str | Path, fps: int, *, audio: bool = False) -> None:
        self.path, self.fps, self.with_audio = Path(path), fps, audio
        self.png = self.path.suffix == ""
        if not self.png and self.path.suffix != ".webm":
            raise ValueError(f"{self.path}: record to a .webm file or a directory")
        self.frames = 0
        """Video frames recorded."""
        self.repeated = 0
        """Of them, slots that repeat the previous image (the server's rendering ran late)."""
        self.missing = 0
        """Slots that never came (pts gaps): frames dropped on the way (the ``stats`` message
        says where)."""
        self._next_pts: int | None = None
        self.audio_samples = 0
        self._first_pts: int | None = None
        self._out = self._video = self._audio = self._resample = self._png = self._wav = None

    def add(self, packet: Packet) -> None:
        """Record one packet (raw RGBA video or PCM audio).

        Raises:
            ValueError: an encoded video packet (a webm/mp4 stream's bytes: write those to a
                file as they come instead).
        """
        if packet.is_video and packet.format != RGBA:
            raise ValueError("the Recorder takes raw RGBA frames; an encoded stream's payloads "
                             "are already a file when written out in order")
        if self._first_pts is None:
            if not packet.is_video:
                return  # audio before the first frame has nothing to line up with
            self._first_pts = packet.pts
            self._open(packet.width, packet.height)
        if packet.is_video:
            self._frame(packet)
        elif self.with_audio:
            self._chunk(packet)

    def _open(self, width: int, height: int) -> None:
        if self.png:
            self.path.mkdir(parents=True, exist_ok=True)
            self._png = av.CodecContext.create("png", "w")
            self._png.width, self._png.height, self._png.pix_fmt = width, height, "rgba"
            return
        self._out = av.open(str(self.path), "w", format="webm")
        self._video = self._out.add_stream("libvpx", rate=self.fps)
        self._video.width, self._video.height, self._video.pix_fmt = width, height, "yuva420p"
        # the alpha plane needs auto-alt-ref off; crf 10 keeps the matte's edges
        self._video.codec_context.options = {"auto-alt-ref": "0", "crf": "10", "b": "2M",
                                             "deadline": "good", "cpu-used": "4"}
        if self.with_audio:
            self._audio = self._out.add_stream("libopus", rate=OPUS_RATE)
            self._audio.layout = "mono"

    def _frame(self, packet: Packet) -> None:
        """One frame at its slot: a slot that never came leaves a gap (the previous frame
        holds on in the WebM; no PNG of that number)."""
        if self._next_pts is not None:
            self.missing += max(0, packet.pts - self._next_pts)
        self._next_pts = packet.pts + 1
        self.repeated += packet.repeated
        slot = packet.pts - self._first_pts
        frame = av.VideoFrame.from_bytes(packet.payload, packet.width, packet.height,
                                         format="rgba")
        if self.png:
            with open(self.path / f"frame_{slot:06d}.png", "wb") as f:
                for p in self._png.encode(frame):
                    f.write(bytes(p))
        else:
            frame.pts, frame.time_base = slot, Fraction(1, self.fps)
            self._out.mux(self._video.encode(frame))
        self.frames += 1

    def _chunk(self, packet: Packet) -> None:
        """Lay the chunk at its frame's time (silence before it if none played there)."""
        rate = packet.sample_rate_hz
        start = round((packet.pts - self._first_pts) * rate / self.fps)
        pcm = b"\0" * (2 * max(0, start - self.audio_samples)) + packet.payload
        if self.png:
            if self._wav is None:
                self._wav = wave.open(str(self.path / "audio.wav"), "wb")
                self._wav.setnchannels(1)
                self._wav.setsampwidth(2)
                self._wav.setframerate(rate)
            self._wav.writeframes(pcm)
        else:
            if self._resample is None:
                self._resample = av.AudioResampler(format="s16", layout="mono",
                                                   rate=OPUS_RATE, frame_size=960)
            frame = av.AudioFrame(format="s16", layout="mono", samples=len(pcm) // 2)
            frame.planes[0].update(pcm)
            frame.sample_rate, frame.time_base = rate, Fraction(1, rate)
            frame.pts = self.audio_samples
            for f in self._resample.resample(frame):
                self._out.mux(self._audio.encode(f))
        self.audio_samples += len(pcm) // 2

    def close(self) -> None:
        """Finish the file."""
        if self._wav is not None:
            self._wav.close()
        if self.png:
            return
        if self._out is None:
            raise ValueError("no video frame was recorded")
        self._out.mux(self._video.encode(None))
        if self._audio is not None:
            if self._resample is not None:
                for f in self._resample.resample(None):
                    self._out.mux(self._audio.encode(f))
            self._out.mux(self._audio.encode(None))
        self._out.close()
