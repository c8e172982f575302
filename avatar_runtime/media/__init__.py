"""Offline media files for rendered avatar frames: writers (WebM alpha, MP4, PNG) and readers.

numpy, av and pillow only. The live stream's packet encoders are a different job (``encode/``);
these write whole clips for people, tools and tests.
"""

from __future__ import annotations

from avatar_runtime.media.base import FrameWriter, composite_over
from avatar_runtime.media.readers import AudioTrack, Clip, read_png_sequence, read_video
from avatar_runtime.media.writers import open_writer, output_kind, write_video

__all__ = [
    "AudioTrack",
    "Clip",
    "FrameWriter",
    "composite_over",
    "open_writer",
    "output_kind",
    "read_png_sequence",
    "read_video",
    "write_video",
]
