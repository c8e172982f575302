"""Live streams: one call per frame returns the bytes the stream grew by.

Three formats, each one valid byte stream from the first call on, to append to a MediaSource
``SourceBuffer`` in order (or write to a file) as they come:

* ``webm-vp8`` / ``webm-vp9``: WebM, the matte as the codec's alpha plane (``yuva420p``; VP8
  needs ``auto-alt-ref=0``). The muxer runs in live mode (no cues, unknown segment size) and
  starts a cluster at every frame with no interleaving delay, so each frame's block leaves it
  when the next frame arrives: one frame (40 ms) behind the encoder.
* ``mp4-h264-packed``: fragmented MP4 (a fragment per frame), H.264 for players without VP8
  alpha. H.264 has no alpha, so each frame is packed twice as wide: the colour on the left, the
  matte as grey on the right (the usual trick); a client unpacks it (``unpack_packed``, or a
  two-texture-lookup shader).

Video only: a live stream's audio track would have gaps while the avatar idles, which stalls a
media element, so the speech travels beside it (PCM messages). Realtime settings, one thread:
about 1-4 ms a 256 px frame on this machine (``benchmarks/bench_stream_encode.py``).
"""

from __future__ import annotations

import io
from fractions import Fraction

import av
import numpy as np

from avatar_runtime.errors import ParameterError

#: stream format -> (muxer, libav encoder, its options, pixel format, muxer options)
_WEBM = {"live": "1", "cluster_time_limit": "0", "max_interleave_delta": "1",
         "flush_packets": "1"}
_FMP4 = {"movflags": "frag_every_frame+empty_moov+default_base_moof",
         "max_interleave_delta": "1", "flush_packets": "1"}
STREAM_FORMATS: dict[str, tuple[str, str, dict[str, str], str, dict[str, str]]] = {
    "webm-vp8": ("webm", "libvpx", {"deadline": "realtime", "cpu-used": "8",
                                    "auto-alt-ref": "0", "lag-in-frames": "0", "threads": "1",
                                    "kf-max-dist": "50"}, "yuva420p", _WEBM),
    "webm-vp9": ("webm", "libvpx-vp9", {"deadline": "realtime", "cpu-used": "8",
                                        "lag-in-frames": "0", "threads": "1", "row-mt": "0",
                                        "kf-max-dist": "50"}, "yuva420p", _WEBM),
    "mp4-h264-packed": ("mp4", "libx264", {"preset": "ultrafast", "tune": "zerolatency",
                                           "threads": "1", "g": "50", "profile": "baseline"},
                        "yuv420p", _FMP4),
}
MIME_TYPES = {"webm-vp8": 'video/webm; codecs="vp8"', "webm-vp9": 'video/webm; codecs="vp9"',
              "mp4-h264-packed": 'video/mp4; codecs="avc1.42C01E"'}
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


def pack_alpha(rgba: np.ndarray) -> np.ndarray:
    """(H, W, 4) RGBA -> (H, 2W, 3) RGB: the colour, then the matte as grey."""
    a = rgba[..., 3:4]
    return np.concatenate([rgba[..., :3], np.repeat(a, 3, axis=-1)], axis=1)


def unpack_packed(rgb: np.ndarray) -> np.ndarray:
    """(H, 2W, 3) decoded packed frame -> (H, W, 4) RGBA (the grey's mean is the matte)."""
    w = rgb.shape[1] // 2
    alpha = rgb[:, w:].mean(axis=-1, keepdims=True).round().astype(np.uint8)
    return np.concatenate([rgb[:, :w], alpha], axis=-1)


class LiveStreamEncoder:
    """Encode RGBA frames into a live byte stream (module docstring).

    Args:
        fmt: ``webm-vp8``, ``webm-vp9`` or ``mp4-h264-packed``.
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
            raise ParameterError(f"a live stream needs even sizes of at least 16, got {size}")
        muxer, encoder, options, pix_fmt, mux_options = STREAM_FORMATS[fmt]
        self.format, self.size, self.fps = fmt, size, fps
        self.packed = fmt.endswith("-packed")
        self._sink = _Sink()
        self._out = av.open(self._sink, "w", format=muxer, buffer_size=4096,
                            options=dict(mux_options))
        self._video = self._out.add_stream(encoder, rate=fps)
        self._video.width, self._video.height = (2 * width if self.packed else width), height
        self._video.pix_fmt = pix_fmt
        self._video.bit_rate = bitrate
        self._video.codec_context.options = dict(options)
        self.frames = 0
        self.bytes_out = 0
        self._closed = False

    def encode(self, rgba: np.ndarray) -> bytes:
        """Add one (H, W, 4) uint8 frame; the bytes the stream grew by (possibly none)."""
        if self._closed:
            raise ParameterError("this stream encoder is closed")
        pixels = np.ascontiguousarray(rgba, np.uint8)
        if self.packed:
            frame = av.VideoFrame.from_ndarray(pack_alpha(pixels), format="rgb24")
        else:
            frame = av.VideoFrame.from_ndarray(pixels, format="rgba")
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
