"""Sessions: utterances in, paced RGBA frames out (``AvatarSession``), and offline rendering.

``Engine`` holds one bundle's models for a process; ``AvatarSession`` is one conversation on it;
``render_offline`` renders one utterance as fast as possible. See ``docs/runtime.md``.
"""

from __future__ import annotations

from avatar_runtime.session.engine import Engine, StageTimes
from avatar_runtime.session.frames import AudioChunk, Event, Frame, VideoFrame
from avatar_runtime.session.offline import (
    OfflineRender,
    iter_offline,
    render_offline,
    render_to_file,
)
from avatar_runtime.session.session import AvatarSession
from avatar_runtime.session.track import BLEND_FRAMES, Track
from avatar_runtime.session.utterance import Keyframe, Style, StyleValue, Timeline, Utterance

__all__ = [
    "BLEND_FRAMES",
    "AudioChunk",
    "AvatarSession",
    "Engine",
    "Event",
    "Frame",
    "Keyframe",
    "OfflineRender",
    "StageTimes",
    "Style",
    "StyleValue",
    "Timeline",
    "Track",
    "Utterance",
    "VideoFrame",
    "iter_offline",
    "render_offline",
    "render_to_file",
]
