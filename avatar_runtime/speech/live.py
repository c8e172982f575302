"""Live audio: visemes for speech as it arrives, with a bounded lookahead.

``LiveAligner`` runs PocketSphinx's phone recognition (``recognizer``, the shipped phone LM)
incrementally: the audio is fed in fixed ``BLOCK_S`` blocks whatever sizes it arrives in, and
after each block, every 25 fps frame whose centre lies ``MARGIN_S`` or more behind the audio
decoded so far is committed from the current best hypothesis, never to change. A frame the
hypothesis does not reach yet is committed anyway once it is ``MAX_LAG_S`` behind (as
silence). ``finish`` commits the rest from the final hypothesis. So the
result depends on the audio alone, never on how it was chunked, and the lookahead (the delay a
live face adds) is bounded by ``MAX_LAG_S``.

``LiveAudio`` is the input side: raw PCM (s16le at a declared rate) or Opus packets, decoded
and resampled with state kept across chunks, to the aligner's 16 kHz and the session's rate.
"""

from __future__ import annotations

import threading

import numpy as np

from avatar_runtime.errors import AudioError
from avatar_runtime.speech.decode import StreamResampler, check_rate
from avatar_runtime.speech.recognizer import FRAME_S, OFFSET_S, RATE_HZ, Recognizer, start
from avatar_runtime.text.visemes import SIL, phoneme_to_viseme

BLOCK_S = 0.04
MARGIN_S = 0.1
"""A frame is committed once the audio decoded reaches this far past its centre..."""
MAX_LAG_S = 0.2
"""...or, whatever the hypothesis, this far."""
FORMATS = ("pcm_s16le", "opus")
MAX_PACKET_BYTES = 64 * 1024


def _viseme(phone: str) -> int:
    try:
        return phoneme_to_viseme("sil" if phone.upper() in ("SIL", "+NSN+", "+SPN+") else phone)
    except Exception:  # noqa: BLE001 - a filler the tables lack is silence
        return SIL


class LiveAligner:
    """16 kHz int16 audio in, committed viseme frames out (module docstring).

    Args:
        recognizer: whose phone decoder this stream borrows (``Recognizer.live_decoder``).
        fps: the frame rate of the visemes.
    """

    def __init__(self, recognizer: Recognizer, fps: int = 25) -> None:
        self.recognizer, self.fps = recognizer, fps
        self.decoder = recognizer.live_decoder()
        start(self.decoder)
        self._buf = np.zeros(0, np.int16)
        self.fed = 0  # samples given to the decoder
        self.committed: list[int] = []
        self._last = SIL
        self._open = True
        self._taken = 0
        self.forced = 0
        """Frames committed early because the renderer could not wait (``force``)."""
        self._lock = threading.Lock()  # feed (a worker thread) and force (the event loop)

    def _segments(self) -> list[tuple[str, int, int]]:
        return [(s.word, s.start_frame, s.end_frame + 1) for s in (self.decoder.seg() or [])]

    def _label(self, segs: list[tuple[str, int, int]], k: int) -> int | None:
        centre = int(((k + 0.5) / self.fps - OFFSET_S) / FRAME_S)
        for word, a, b in reversed(segs):
            if a <= centre < b:
                return _viseme(word)
        return None

    def feed(self, pcm: np.ndarray) -> list[int]:
        """Add 16 kHz samples; return the visemes of the frames this committed."""
        block = round(BLOCK_S * RATE_HZ)
        with self._lock:
            return self._feed(np.asarray(pcm, np.int16).reshape(-1), block)

    def _feed(self, pcm: np.ndarray, block: int) -> list[int]:
        self._buf = np.concatenate([self._buf, pcm])
        out: list[int] = []
        while len(self._buf) >= block:
            chunk, self._buf = self._buf[:block], self._buf[block:]
            self.decoder.process_raw(chunk.tobytes(), full_utt=False)
            self.fed += block
            out += self._commit(final=False)
        return out

    def _commit(self, *, final: bool) -> list[int]:
        now = self.fed / RATE_HZ
        segs = self._segments()
        out = []
        total = int(np.floor(now * self.fps + 1e-9)) if not final \
            else int(np.ceil(now * self.fps - 1e-9))
        k = len(self.committed)
        while k < total:
            centre = (k + 0.5) / self.fps
            if not final and centre > now - MARGIN_S:
                break
            label = self._label(segs, k)
            if label is None:
                if not final and centre > now - MAX_LAG_S:
                    break
                label = self._last if final else SIL
            self._last = label
            self.committed.append(label)
            out.append(label)
            k += 1
        return out

    def take(self) -> list[int]:
        """The frames committed since the last ``take``, in order (whichever thread committed
        them)."""
        with self._lock:
            out = self.committed[self._taken:]
            self._taken = len(self.committed)
            return out

    def force(self, frames: int) -> list[int]:
        """Commit up to ``frames`` frames now, as far as the audio fed reaches, from the
        current hypothesis (or the phone before, or silence): a renderer that cannot wait."""
        with self._lock:
            if not self._open:
                return []
            reach = min(frames, int(self.fed / RATE_HZ * self.fps))
            segs = self._segments()
            out = []
            for k in range(len(self.committed), reach):
                label = self._label(segs, k)
                label = self._last if label is None else label
                self._last = label
                self.committed.append(label)
                out.append(label)
            self.forced += len(out)
            return out

    def finish(self) -> list[int]:
        """Feed the rest, end the utterance and commit every remaining frame."""
        with self._lock:
            if not self._open:
                return []
            if len(self._buf):
                self.decoder.process_raw(self._buf.tobytes(), full_utt=False)
                self.fed += len(self._buf)
                self._buf = self._buf[:0]
            self.decoder.end_utt()
            self._open = False
            out = self._commit(final=True)
            self.recognizer.return_decoder(self.decoder)
            return out

    def close(self) -> None:
        """Give the decoder back without committing (a stream cut off)."""
        with self._lock:
            if self._open:
                self._open = False
                try:
                    self.decoder.end_utt()
                finally:
                    self.recognizer.return_decoder(self.decoder)


class LiveAudio:
    """A client's live audio: chunks in, (16 kHz for the aligner, ``out_hz`` to play) out.

    Args:
        fmt: ``"pcm_s16le"`` (mono samples at ``sample_rate_hz``) or ``"opus"`` (one packet
            per chunk, 48 kHz).
        sample_rate_hz: the declared rate of PCM (8-96 kHz; Opus: ignored, always 48 kHz).
        out_hz: the session's audio rate.

    Raises:
        AudioError: an unknown format or a bad rate.
    """

    def __init__(self, fmt: str, sample_rate_hz: int, out_hz: int) -> None:
        if fmt not in FORMATS:
            raise AudioError(f"live audio is one of {', '.join(FORMATS)}, not {fmt!r}")
        self.fmt = fmt
        rate = 48000 if fmt == "opus" else check_rate(sample_rate_hz)
        self.rate_hz = rate
        self._to_asr, self._to_out = StreamResampler(rate, RATE_HZ), StreamResampler(rate, out_hz)
        self._opus = None
        if fmt == "opus":
            import av

            self._opus = av.CodecContext.create("libopus", "r")
            self._opus.sample_rate, self._opus.layout = 48000, "mono"
            self._packet = av.Packet
        self.samples = 0

    def decode(self, data: bytes) -> np.ndarray:
        """One chunk as int16 mono at ``rate_hz``.

        Raises:
            AudioError: an odd byte count of PCM, an oversized or undecodable Opus packet.
        """
        if len(data) > MAX_PACKET_BYTES:
            raise AudioError(f"an audio chunk may hold at most {MAX_PACKET_BYTES} bytes")
        if self._opus is None:
            if len(data) % 2:
                raise AudioError("PCM s16le chunks hold whole 2-byte samples")
            return np.frombuffer(data, "<i2").astype(np.int16)
        import av

        try:
            frames = self._opus.decode(self._packet(data))
        except (av.FFmpegError, ValueError) as err:
            raise AudioError(f"an Opus packet cannot be decoded: {err}") from None
        out = [f.to_ndarray().reshape(-1) for f in frames]
        if not out:
            return np.zeros(0, np.int16)
        pcm = np.concatenate(out)
        if pcm.dtype != np.int16:  # libopus may decode to float
            pcm = np.clip(pcm * 32767.0, -32768, 32767).astype(np.int16)
        return pcm

    def push(self, data: bytes) -> tuple[np.ndarray, np.ndarray]:
        """(16 kHz samples, ``out_hz`` samples) of one chunk."""
        pcm = self.decode(data)
        self.samples += len(pcm)
        return self._to_asr.push(pcm), self._to_out.push(pcm)

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        return self._to_asr.push(None), self._to_out.push(None)
