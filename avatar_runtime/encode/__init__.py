"""Live-stream encoders: frames in, bytes of a growing stream out (synchronous kernels).

``WebMStreamEncoder`` makes a WebM byte stream (VP8 or VP9 with the alpha matte) that a browser
appends to a MediaSource as it arrives. The offline files are ``avatar_runtime.media``.
"""

from avatar_runtime.encode.webm import STREAM_FORMATS, WebMStreamEncoder

__all__ = ["STREAM_FORMATS", "WebMStreamEncoder"]
