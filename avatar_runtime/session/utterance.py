"""What a session is asked to say: the ``Utterance`` and ``Style`` models, and their resolution.

An utterance is exactly one of: ``text`` (spoken by the TTS engine, or through the text frontend
in silence when ``tts`` is False), ``audio`` (the user's own speech, aligned by
``avatar_runtime.speech``, optionally with its ``transcript``), ``phonemes`` (format (a) of
``avatar_runtime.text.timings``), ``visemes`` (format (e)), ``polly_marks`` (b),
``azure_visemes`` (c) or ``textgrid`` (d). Its style is a
preset name, a 128-d ``z_style``, a point of the 2-D style space, or keyframes ``(t_s, style)``
blended linearly over time; each with an ``intensity`` that scales its offset from the avatar's
neutral style (``Engine.z_style``). These pydantic models are the boundary: the server's
request bodies are built from them, so a bad request fails here with a clear message and never
reaches a model.

``resolve_timeline`` turns an utterance into the per-frame viseme IDs (lead and trail silence
included) and, with TTS or audio, the speech whose PCM the frames follow.
"""

from __future__ import annotations

import base64
import binascii
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from avatar_runtime.audio.tts import Speech, TTSEngine
from avatar_runtime.errors import ParameterError
from avatar_runtime.text.frames import frame_count, sample_frames
from avatar_runtime.text.frontend import TextFrontend
from avatar_runtime.text.textgrid import parse_textgrid
from avatar_runtime.text.timings import (
    parse_azure_visemes,
    parse_phoneme_list,
    parse_polly_marks,
    parse_viseme_list,
    phonemes_to_visemes,
)

_CONFIG = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
MAX_KEYFRAMES = 32
LEAD_S = 0.2
"""Silence before the speech: the mouth starts closed, so entering speech needs no jump."""
TRAIL_S = 0.2
"""Silence after the speech, for the same reason at its end."""
INPUT_FIELDS = ("text", "audio", "phonemes", "visemes", "polly_marks", "azure_visemes",
                "textgrid")
AUDIO_RATE_HZ = 22050
"""The rate a session streams a user's own audio at (espeak-ng's, so one session has one)."""
MAX_AUDIO_B64 = 24 * 2**20
"""Longest base64 ``audio`` string (``decode.MAX_AUDIO_BYTES`` of audio, encoded)."""

STYLE_LIMIT = 100.0
"""Largest magnitude of one ``z_style`` or style-point component: styles live near the prior
(components of a few units); this keeps absurd values (1e300 overflows float32) at the boundary."""
MAX_INTENSITY = 1.5
"""Largest ``intensity``: half again the style's own offset from neutral, past which the face
leaves what the actor performed."""
Intensity = Annotated[float, Field(ge=0.0, le=MAX_INTENSITY)]
Component = Annotated[float, Field(ge=-STYLE_LIMIT, le=STYLE_LIMIT)]
Vector = Annotated[list[Component], Field(min_length=128, max_length=128)]
Point = tuple[Component, Component]


class StyleValue(BaseModel):
    """One style: exactly one of ``preset``, ``z_style`` or ``point``."""

    model_config = _CONFIG

    preset: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    """The name of one of the bundle's style presets."""
    z_style: Vector | None = None
    """A 128-d style vector."""
    point: Point | None = None
    """A point of the 2-D style space (decoded by the bundle's 2-D style decoder)."""
    intensity: Intensity = 1.0
    """How much of the style: 0 is the avatar's neutral style, 1 the style itself, up to
    ``MAX_INTENSITY``; it scales ``z_style``'s offset from neutral."""

    @model_validator(mode="after")
    def _one(self) -> StyleValue:
        given = [k for k in ("preset", "z_style", "point") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("a style needs exactly one of preset, z_style or point, got "
                             f"{', '.join(given) or 'none'}")
        return self


class Keyframe(StyleValue):
    """A style at a time of the utterance (seconds from its first frame)."""

    t_s: Annotated[float, Field(ge=0.0, le=3600.0)]


class Style(BaseModel):
    """A style, or keyframes blended linearly between their times (held before the first and
    after the last)."""

    model_config = _CONFIG

    preset: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    z_style: Vector | None = None
    point: Point | None = None
    keyframes: Annotated[list[Keyframe], Field(min_length=1, max_length=MAX_KEYFRAMES)] | None \
        = None
    intensity: Intensity | None = None
    """``StyleValue.intensity`` of a single style (default 1); keyframes carry their own."""

    @model_validator(mode="before")
    @classmethod
    def _shorthand(cls, data: Any) -> Any:
        """``"happy"`` -> preset, 128 numbers -> z_style, 2 numbers -> point."""
        if isinstance(data, str):
            return {"preset": data}
        if isinstance(data, (list, tuple, np.ndarray)):
            values = list(data)
            return {"point": values} if len(values) == 2 else {"z_style": values}
        return data

    @model_validator(mode="after")
    def _one(self) -> Style:
        given = [k for k in ("preset", "z_style", "point", "keyframes")
                 if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("a style needs exactly one of preset, z_style, point or keyframes, "
                             f"got {', '.join(given) or 'none'}")
        if self.keyframes is not None and self.intensity is not None:
            raise ValueError("style keyframes carry their own intensity: give it per keyframe")
        if self.keyframes is not None:
            times = [k.t_s for k in self.keyframes]
            if times != sorted(times):
                raise ValueError("style keyframes must be in time order")
        return self

    def values(self) -> list[tuple[float, StyleValue]]:
        """The keyframes as (t_s, single style); a plain style is one keyframe at 0."""
        if self.keyframes is not None:
            return [(k.t_s, StyleValue(preset=k.preset, z_style=k.z_style, point=k.point,
                                       intensity=k.intensity)) for k in self.keyframes]
        return [(0.0, StyleValue(preset=self.preset, z_style=self.z_style, point=self.point,
                                 intensity=1.0 if self.intensity is None else self.intensity))]


class Utterance(BaseModel):
    """One thing to say: exactly one timing input, an optional style, optional TTS."""

    model_config = _CONFIG

    text: Annotated[str, Field(min_length=1, max_length=20_000)] | None = None
    audio: Annotated[str, Field(min_length=1, max_length=MAX_AUDIO_B64)] | None = None
    """Speech, base64: WAV, FLAC, MP3, Ogg or WebM Opus, AAC/M4A (read by content). The mouth
    follows it and the session streams it back, resampled; espeak does not speak."""
    transcript: Annotated[str, Field(min_length=1, max_length=20_000)] | None = None
    """What ``audio`` says, if known: alignment is then forced, and better."""
    phonemes: list[dict[str, Any]] | None = None
    """``[{"phoneme", "start_s", "end_s"}]``, ARPAbet or IPA."""
    visemes: list[dict[str, Any]] | None = None
    """``[{"viseme", "start_s", "end_s"}]``, OVR-15 names or IDs."""
    polly_marks: str | None = None
    """Amazon Polly speech marks (JSON lines)."""
    azure_visemes: list[dict[str, Any]] | None = None
    """Azure viseme events ``[{"viseme_id", "audio_offset"}]``."""
    textgrid: str | None = None
    """A Praat TextGrid with a phones tier."""
    more: bool = False
    """Text only: more follows. The utterance stays open, speaks each sentence as it is
    complete, and takes more text (``AvatarSession.append``) until ``end``."""
    style: Style | None = None
    """None: the session's current style."""
    tts: bool | None = None
    """Speak ``text`` with the TTS engine: the frames follow its audio, which is sent too. None
    (the default): speak it; False: the face moves in silence."""
    voice: Annotated[str, Field(min_length=1, max_length=40)] = "en-us"
    rate: Annotated[float, Field(ge=0.5, le=2.0)] = 1.0
    """Speaking-rate factor."""

    @model_validator(mode="before")
    @classmethod
    def _from_text(cls, data: Any) -> Any:
        return {"text": data} if isinstance(data, str) else data

    @model_validator(mode="after")
    def _one_input(self) -> Utterance:
        given = [k for k in INPUT_FIELDS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"an utterance needs exactly one of {', '.join(INPUT_FIELDS)}; "
                             f"got {', '.join(given) or 'none'}")
        if self.tts and self.text is None:
            raise ValueError("tts needs text: timings and audio come with their own audio")
        if self.transcript is not None and self.audio is None:
            raise ValueError("transcript goes with audio")
        if self.more and self.text is None:
            raise ValueError("more (an open utterance) goes with text")
        return self

    @property
    def spoken(self) -> bool:
        """Whether the TTS engine speaks this utterance (text, unless ``tts`` is False)."""
        return self.text is not None and self.tts is not False


def parse_model(model: type, value: Any, what: str) -> Any:
    """``model.model_validate(value)`` with a one-sentence ``ParameterError`` on failure."""
    if isinstance(value, model):
        return value
    try:
        return model.model_validate(value)
    except ValidationError as exc:
        first = exc.errors(include_url=False, include_input=False)[0]
        loc = ".".join(str(p) for p in first["loc"])
        msg = str(first["msg"]).removeprefix("Value error, ")
        raise ParameterError(f"bad {what}{f' at {loc}' if loc else ''}: {msg}") from None


def style_keyframes(engine: Any, style: Style) -> tuple[np.ndarray, list[float]]:
    """(K, 128) z_style of each keyframe (through ``engine.z_style``) and their times in s."""
    values = style.values()
    return (np.stack([engine.z_style(v) for _, v in values]), [t for t, _ in values])


@dataclass(frozen=True)
class Timeline:
    """An utterance resolved to frames: ``visemes`` (T,) int64 at ``fps``; ``speech_start``
    the frame where the speech (and its audio) begins; ``speech`` the TTS output, or the user's
    audio with its aligned phonemes, or None."""

    visemes: np.ndarray
    speech_start: int
    fps: int
    speech: Speech | None = None
    text: str = ""
    alignment: str | None = None
    """How the timings of a user's audio were found (``Alignment.method``); None otherwise."""

    @property
    def duration_s(self) -> float:
        return len(self.visemes) / self.fps


def resolve_timeline(utt: Utterance, frontend: TextFrontend, tts: TTSEngine | None = None, *,
                     max_duration_s: float = 120.0, aligner: Any = None) -> Timeline:
    """Per-frame visemes for ``utt``, with ``LEAD_S`` / ``TRAIL_S`` of silence around them.

    Text is spoken by ``tts`` unless the utterance says ``"tts": false``; without an engine
    (``tts`` None) text the utterance does not ask to speak moves the face in silence.

    Raises:
        TextError / TimingError: the text or timings are bad (the message names the item).
        AudioError: the audio cannot be decoded, holds no speech, or is too long.
        TTSUnavailableError: ``"tts": true`` but no engine was given.
    """
    from avatar_runtime.errors import TTSUnavailableError

    fps = frontend.fps
    limit = {"max_duration_s": max_duration_s}
    lead = frame_count(LEAD_S, fps)
    if utt.audio is not None:
        speech, method = _aligned_speech(utt, aligner, max_duration_s)
        items = phonemes_to_visemes(speech.phonemes, **limit)
        frames = sample_frames(items, fps=fps, duration_s=speech.duration_s, lead_s=LEAD_S,
                               trail_s=TRAIL_S, **limit)
        return Timeline(frames, lead, fps, speech, speech.text, method)
    if utt.text is not None and (utt.tts is True or (utt.tts is None and tts is not None)):
        if tts is None:
            raise TTSUnavailableError("tts is on but no TTS engine was given")
        speech = tts.synthesize(utt.text, voice=utt.voice, rate=utt.rate)
        if speech.duration_s > max_duration_s:
            raise ParameterError(f"the speech lasts {speech.duration_s:.1f} s, longer than the "
                                 f"limit of {max_duration_s:g} s")
        items = phonemes_to_visemes(speech.phonemes, **limit)
        frames = sample_frames(items, fps=fps, duration_s=speech.duration_s, lead_s=LEAD_S,
                               trail_s=TRAIL_S, **limit)
        return Timeline(frames, lead, fps, speech, speech.text)
    if utt.text is not None:
        result = frontend.run(utt.text, rate=utt.rate, lead_s=LEAD_S, trail_s=TRAIL_S)
        if result.speech_s > max_duration_s:
            raise ParameterError(f"the text takes {result.speech_s:.1f} s to say, longer than "
                                 f"the limit of {max_duration_s:g} s")
        return Timeline(np.asarray(result.visemes), lead, fps, None, result.normalized)
    if utt.phonemes is not None:
        items = phonemes_to_visemes(parse_phoneme_list(utt.phonemes, **limit), **limit)
    elif utt.textgrid is not None:
        items = phonemes_to_visemes(parse_textgrid(utt.textgrid, **limit), **limit)
    elif utt.visemes is not None:
        items = parse_viseme_list(utt.visemes, **limit)
    elif utt.polly_marks is not None:
        items = parse_polly_marks(utt.polly_marks, **limit)
    else:
        items = parse_azure_visemes(utt.azure_visemes or [], **limit)
    frames = sample_frames(items, fps=fps, lead_s=LEAD_S, trail_s=TRAIL_S, **limit)
    return Timeline(frames, lead, fps)



def _aligned_speech(utt: Utterance, aligner: Any, max_duration_s: float) -> tuple[Speech, str]:
    """The user's audio as ``Speech``: decoded, aligned, resampled to ``AUDIO_RATE_HZ``."""
    from avatar_runtime.errors import AudioError
    from avatar_runtime.speech.decode import decode_audio

    if aligner is None:
        raise AudioError("this session has no aligner for audio input")
    try:
        data = base64.b64decode(utt.audio or "", validate=True)
    except (binascii.Error, ValueError):
        raise AudioError("audio must be base64 (RFC 4648, no line breaks)") from None
    audio = decode_audio(data, AUDIO_RATE_HZ, max_s=max_duration_s)
    found = aligner.align(audio, utt.transcript)
    return Speech(audio.pcm, audio.sample_rate_hz, found.phonemes, audio.duration_s,
                  found.transcript), found.method


def speak_piece(piece: str, utt: Utterance, frontend: TextFrontend, tts: TTSEngine | None, *,
                max_duration_s: float) -> tuple[np.ndarray, np.ndarray | None]:
    """One sentence of a long or streamed text: its visemes (no lead or trail) and, spoken,
    its PCM at ``AUDIO_RATE_HZ`` (None in silence).

    Raises:
        TextError / TTSError / ParameterError: as ``resolve_timeline``.
    """
    fps, limit = frontend.fps, {"max_duration_s": max_duration_s}
    if tts is None:
        result = frontend.run(piece, rate=utt.rate)
        if result.speech_s > max_duration_s:
            raise ParameterError(f"a sentence takes {result.speech_s:.1f} s to say, longer than "
                                 f"the limit of {max_duration_s:g} s")
        return np.asarray(result.visemes), None
    speech = tts.synthesize(piece, voice=utt.voice, rate=utt.rate)
    if speech.duration_s > max_duration_s:
        raise ParameterError(f"a sentence lasts {speech.duration_s:.1f} s, longer than the "
                             f"limit of {max_duration_s:g} s")
    items = phonemes_to_visemes(speech.phonemes, **limit)
    frames = sample_frames(items, fps=fps, duration_s=speech.duration_s, **limit)
    pcm = speech.pcm
    if speech.sample_rate_hz != AUDIO_RATE_HZ:
        from avatar_runtime.speech.decode import resample

        pcm = resample(pcm, speech.sample_rate_hz, AUDIO_RATE_HZ)
    return frames, pcm
