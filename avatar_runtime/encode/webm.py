"""A live WebM stream with alpha: one call per frame returns the bytes the stream grew by.

The muxer runs in live mode (no cues, unknown segment size) and starts a cluster at every
frame, with no interleaving delay, so each frame's block leaves the muxer when the next frame
arrives: the stream runs one frame (40 ms) behind the encoder, and ``close()`` returns the last
block. The bytes are a valid WebM stream from the first call on (EBML header, tracks, then
clusters), so they can be appended to a MediaSource ``SourceBuffer`` in order, or written to a
file, as they come. Video only: a live stream's audio track would have gaps while the avatar
idles, which stalls a media element, so the speech travels beside it (PCM messages).

VP8 and VP9 keep the matte as the codec's alpha plane (``yuva420p``; VP8 needs
``auto-alt-ref=0``). Realtime settings, one thread: about 2-3 ms a 256 px frame on this machine
(``benchmarks/bench_stream_encode.py`` has the bitrate-quality table).
"""

from __future__ import annotations

import io
from fractions import Fraction

import av
import numpy as np

from avatar_runtime.errors import ParameterError

#: stream format -> (libav encoder, its options)
STREAM_FORMATS: dict[str, tuple[str, dict[str, str]]] = {
    "webm-vp8": ("libvpx", {"deadline": "realtime", "cpu-used": "8", "auto-alt-ref": "0",
                            "lag-in-frames": "0", "threads": "1", "kf-max-dist": "50"}),
    "webm-vp9": ("libvpx-vp9", {"deadline": "realtime", "cpu-used": "8", "lag-in-frames": "0",
                                "threads": "1", "row-mt": "0", "kf-max-dist": "50"}),
}
DEFAULT_BITRATE = 1_000_000


class _Sink(io.RawIOBase):
    """Collects what the muxer writes."""

    def __init__(self) -> None:
        self.data = bytearray()

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:  # noqa: ANN001 (a buffer)
        self.data += b
        return len(b)

    def take(self) -> bytes:
        out, self.data = bytes(self.data), bytearray()
        return out


class WebMStreamEncoder:
    """Encode RGBA frames into a live WebM byte stream (module docstring).

    Args:
        fmt: ``webm-vp8`` or ``webm-vp9``.
        size: (width, height), both even.
        fps: frames per second of the stream.
        bitrate: target bits per second.
    """

    def __init__(self, fmt: str, size: tuple[int, int], fps: int = 25, *,
                 bitrate: int = DEFAULT_BITRATE) -> None:
        if fmt not in STREAM_FORMATS:
            raise ParameterError(f"unknown stream format {fmt!r}; known: "
                                 f"{', '.join(STREAM_FORMATS)}")
        width, height = size
        if width % 2 or height % 2 or width < 16 or height < 16:
            raise ParameterError(f"a WebM stream needs even sizes of at least 16, got {size}")
        encoder, options = STREAM_FORMATS[fmt]
        self.format, self.size, self.fps = fmt, size, fps
        self._sink = _Sink()
        self._out = av.open(self._sink, "w", format="webm", buffer_size=4096,
                            options={"live": "1", "cluster_time_limit": "0",
                                     "max_interleave_delta": "1", "flush_packets": "1"})
        self._video = self._out.add_stream(encoder, rate=fps)
        self._video.width, self._video.height = width, height
        self._video.pix_fmt = "yuva420p"
        self._video.bit_rate = bitrate
        self._video.codec_context.options = dict(options)
        self.frames = 0
        self.bytes_out = 0
        self._closed = False

    def encode(self, rgba: np.ndarray) -> bytes:
        """Add one (H, W, 4) uint8 frame; the bytes the stream grew by (possibly none)."""
        if self._closed:
            raise ParameterError("this stream encoder is closed")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgba, np.uint8), format="rgba")
        frame.pts, frame.time_base = self.frames, Fraction(1, self.fps)
        self._out.mux(self._video.encode(frame))
        self.frames += 1
        return self._take()

    def _take(self) -> bytes:
        data = self._sink.take()
        self.bytes_out += len(data)
        return data

    def close(self) -> bytes:
        """End the stream; the last bytes."""
        if self._closed:
            return b""
        self._closed = True
        self._out.mux(self._video.encode(None))
        self._out.close()
        return self._take()
