"""Live-stream encoders: frames in, bytes of a growing stream out (synchronous kernels).

``LiveStreamEncoder`` makes a WebM (VP8 or VP9 with the alpha matte) or fragmented-MP4 (H.264
with the matte packed beside the colour) byte stream that a browser appends to a MediaSource
as it arrives. The offline files are ``avatar_runtime.media``.
"""

from avatar_runtime.encode.live import (
    MIME_TYPES,
    STREAM_FORMATS,
    LiveStreamEncoder,
    pack_alpha,
    unpack_packed,
)

__all__ = ["MIME_TYPES", "STREAM_FORMATS", "LiveStreamEncoder", "pack_alpha", "unpack_packed"]
