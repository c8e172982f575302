"""Offline rendering: one utterance, every frame as fast as the machine goes, no clock.

``render_offline`` is what ``avatar render`` and the bundle writer's proof run: the utterance
starts at frame 0 with no idle before it, and exactly its frames are rendered
(``Timeline.visemes``: lead silence, speech, trail silence).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avatar_runtime.bundle.loader import Bundle
from avatar_runtime.session.engine import Engine
from avatar_runtime.session.track import Track, TrackFrame
from avatar_runtime.session.utterance import (
    Timeline,
    Utterance,
    parse_model,
    resolve_timeline,
    style_keyframes,
)


@dataclass(frozen=True)
class OfflineRender:
    """The frames of one utterance and what made them."""

    frames: np.ndarray
    """(N, H, W, 4) uint8 RGBA, straight alpha (the matte)."""
    params: np.ndarray
    """(N, 518) animation parameters."""
    timeline: Timeline
    fps: int

    @property
    def expected_frames(self) -> int:
        """round(duration x fps): the frames the utterance should have."""
        return round(self.timeline.duration_s * self.fps)

    @property
    def audio(self) -> tuple[np.ndarray, int, int] | None:
        """(PCM int16, sample rate, frame where it starts) of the TTS speech, or None."""
        s = self.timeline.speech
        return None if s is None else (s.pcm, s.sample_rate_hz, self.timeline.speech_start)


def iter_offline(engine: Engine, utterance: Utterance | str | dict, *, seed: int = 0,
                 batch: int = 4, max_duration_s: float = 120.0,
                 ) -> tuple[Timeline, Iterator[tuple[list[TrackFrame], np.ndarray]]]:
    """The utterance's timeline and an iterator of (track frames, RGBA batch), in order.

    Raises:
        ParameterError / TextError / TimingError: a bad utterance, or one longer than
            ``max_duration_s``.
    """
    utt = parse_model(Utterance, utterance, "utterance")
    tts = engine.tts if utt.spoken else None
    aligner = engine.aligner if utt.audio is not None else None
    timeline = resolve_timeline(utt, engine.frontend, tts, max_duration_s=max_duration_s,
                                aligner=aligner)
    style = utt.style
    if style is not None:
        styles, times = style_keyframes(engine, style)
    else:
        styles, times = engine.z_style(None)[None], [0.0]
    track = Track(engine.animator, styles[0], motion=engine.motion, seed=seed, fps=engine.fps)
    track.play_now("offline", timeline, styles, times)

    def run() -> Iterator[tuple[list[TrackFrame], np.ndarray]]:
        left, pending = len(timeline.visemes), deque()
        while left > 0 or pending:
            while left > 0 and len(pending) < 2:  # decode + raster the next while refining
                frames = track.advance(min(batch, left))
                left -= len(frames)
                pending.append((frames, engine.submit(np.stack([f.params for f in frames]))))
            frames, future = pending.popleft()
            yield frames, future.result()

    return timeline, run()


def render_offline(source: Engine | Bundle | str | Path, utterance: Utterance | str | dict, *,
                   profile: str = "cpu", seed: int = 0, max_duration_s: float = 120.0,
                   **engine_args: Any) -> OfflineRender:
    """Render ``utterance`` with ``source`` (an engine, or a bundle to load for ``profile``)."""
    engine = source if isinstance(source, Engine) else Engine(source, profile, **engine_args)
    try:
        timeline, batches = iter_offline(engine, utterance, seed=seed,
                                         max_duration_s=max_duration_s)
        frames, params = [], []
        for tfs, rgba in batches:
            frames.append(rgba)
            params.append(np.stack([f.params for f in tfs]))
        return OfflineRender(np.concatenate(frames), np.concatenate(params), timeline, engine.fps)
    finally:
        if engine is not source:
            engine.close()


def render_to_file(engine: Engine, utterance: Utterance | str | dict, path: str | Path, *,
                   seed: int = 0, max_duration_s: float = 120.0, **writer_args: Any) -> int:
    """Render ``utterance`` into an encoded file (or PNG directory) as it renders, with the TTS
    audio starting with the speech after the lead silence; returns the frames written.

    ``writer_args`` go to ``avatar_runtime.media.open_writer`` (``codec``, ``background``,
    ``overwrite``, ``options``).
    """
    from avatar_runtime.media import open_writer

    timeline, batches = iter_offline(engine, utterance, seed=seed, max_duration_s=max_duration_s)
    speech = timeline.speech
    with open_writer(path, size=engine.size, fps=engine.fps, **writer_args,
                     audio_rate_hz=None if speech is None else speech.sample_rate_hz) as out:
        if speech is not None:
            lead = round(timeline.speech_start * speech.sample_rate_hz / engine.fps)
            out.write_audio(np.concatenate([np.zeros(lead, np.int16), speech.pcm]))
        for _, rgba in batches:
            out.write(rgba)
    return out.frames_written
