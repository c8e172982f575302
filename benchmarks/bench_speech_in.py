"""Speech in, timed: TTFF for long and streamed text, and live audio's latency and sync.

    cd benchmarks && ../.venv/bin/python bench_speech_in.py [--runs 5] [--json out.json]

All on the default avatar in this process, paced sessions (``AvatarSession``, realtime), each
figure over ``--runs`` utterances said from idle:

* **long text:** TTFF (``say`` to the utterance's first frame) for 1, 10 and 100 sentences,
  spoken sentence by sentence (now), against the same text resolved whole before it starts
  (before: ``sentence_by_sentence=False``, the text resolved whole, allowed past the 30 s
  limit);
* **streamed text:** words arrive one by one at 8 a second (an LLM's pace); TTFF from the first
  word, and from the word that completes the first sentence;
* **live audio:** a recording sent in 20 ms chunks at its own pace (a microphone). Latency: the
  first chunk sent to the first video frame of the utterance, p50 / p95. A/V offset: the lag
  that best lines up the mouth's openness in the stream (from the streamed visemes) with the
  same measure from a forced alignment of the audio as it came back in the stream. Agreement:
  the streamed visemes against the same audio aligned whole by the live aligner (chunking) and
  by the default no-transcript method (``words``). The voices: espeak-ng's ``en-us+f3`` and,
  when Debian's ``flite`` is installed, its ``slt`` voice.

Prints the machine first. Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import machine_line

from avatar_runtime.audio.tts import EspeakTTS
from avatar_runtime.session import AudioChunk, AvatarSession, Engine, Event, VideoFrame
from avatar_runtime.speech import decode_audio, default_aligner, resample
from avatar_runtime.speech.live import LiveAligner
from avatar_runtime.text.visemes import VISEMES

ROOT = Path(__file__).resolve().parents[1]
SENTENCE = "The weather tomorrow will be sunny with a light breeze from the west."
LIVE_TEXT = "Please hold the line while I check your booking for next Thursday."
OPEN = {VISEMES.index(v) for v in ("aa", "E", "ih", "oh", "ou")}


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


async def ttff_long(engine: Engine, sentences: int, runs: int, *, whole: bool) -> list[float]:
    text = " ".join([SENTENCE] * sentences)
    out = []
    for r in range(runs):
        async with AvatarSession(engine, seed=r, max_duration_s=3600.0,
                                 sentence_by_sentence=not whole) as s:
            agen = s.frames()
            await agen.__anext__()  # the stream runs, idle
            await asyncio.sleep(0.3)
            t0 = time.perf_counter()
            task = asyncio.ensure_future(s.say(text))
            async for item in agen:
                if isinstance(item, VideoFrame) and item.utterance_id is not None:
                    out.append((time.perf_counter() - t0) * 1e3)
                    break
            await s.interrupt()
            task.cancel()
            try:
                await task
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 - interrupted on purpose
                pass
    return out


async def _feed_words(s: AvatarSession, uid: str, words: list[str], done_at: list[float]
                      ) -> None:
    """The words after the first, 8 a second; ``done_at`` gets the time the first sentence's
    last word is sent."""
    for w in words:
        await asyncio.sleep(1 / 8)
        if w.endswith(".") and not done_at:
            done_at.append(time.perf_counter())
        await s.append(uid, " " + w)
    await s.end(uid)


async def ttff_streamed(engine: Engine, runs: int) -> tuple[list[float], list[float]]:
    words = (SENTENCE + " " + SENTENCE).split()
    first_word, sentence_done = [], []
    for r in range(runs):
        async with AvatarSession(engine, seed=r) as s:
            agen = s.frames()
            await agen.__anext__()
            await asyncio.sleep(0.3)
            t0 = time.perf_counter()
            uid = await s.say({"text": words[0], "more": True})
            done_at: list[float] = []
            feeder = asyncio.ensure_future(_feed_words(s, uid, words[1:], done_at))
            async for item in agen:
                if isinstance(item, VideoFrame) and item.utterance_id == uid:
                    now = time.perf_counter()
                    first_word.append((now - t0) * 1e3)
                    sentence_done.append((now - done_at[0]) * 1e3)
                    break
            await s.interrupt()
            feeder.cancel()
            try:
                await feeder
            except (asyncio.CancelledError, Exception):  # noqa: BLE001
                pass
    return first_word, sentence_done


def voices() -> list[tuple[str, np.ndarray]]:
    """(name, 16 kHz PCM) of the live-audio inputs."""
    tts = EspeakTTS()
    sp = tts.synthesize(LIVE_TEXT, voice="en-us+f3", rate=0.9, pitch=65)
    out = [("espeak-ng en-us+f3", resample(sp.pcm, sp.sample_rate_hz, 16000))]
    if shutil.which("flite"):
        with tempfile.TemporaryDirectory() as d:
            wav = Path(d) / "a.wav"
            subprocess.run(["flite", "-voice", "slt", "-t", LIVE_TEXT, "-o", str(wav)],
                           check=True)
            out.append(("flite slt", decode_audio(wav.read_bytes(), 16000).pcm))
    return out


def openness(visemes: np.ndarray) -> np.ndarray:
    return np.isin(visemes, list(OPEN)).astype(np.float32)


def best_lag(a: np.ndarray, b: np.ndarray, reach: int = 6) -> float:
    """Lag (frames, sub-frame by a parabola) that best aligns b to a."""
    n = min(len(a), len(b))
    a, b = a[:n] - a[:n].mean(), b[:n] - b[:n].mean()
    lags = list(range(-reach, reach + 1))
    c = [float(np.dot(a[max(0, k):n + min(0, k)], b[max(0, -k):n - max(0, k)])) for k in lags]
    i = int(np.argmax(c))
    if 0 < i < len(c) - 1 and (c[i - 1] - 2 * c[i] + c[i + 1]) != 0:
        return lags[i] + 0.5 * (c[i - 1] - c[i + 1]) / (c[i - 1] - 2 * c[i] + c[i + 1])
    return float(lags[i])


async def live_run(engine: Engine, pcm: np.ndarray, seed: int) -> dict:
    async with AvatarSession(engine, seed=seed) as s:
        agen = s.frames()
        await agen.__anext__()
        await asyncio.sleep(0.3)
        uid = await s.open_audio("pcm_s16le", 16000)
        t0 = time.perf_counter()

        async def feed() -> None:
            for i in range(0, len(pcm), 320):
                await s.feed_audio(uid, pcm[i:i + 320].tobytes())
                await asyncio.sleep(max(0.0, t0 + (i + 320) / 16000 - time.perf_counter()))
            await s.end(uid)

        feeder = asyncio.ensure_future(feed())
        first, vis, audio = None, [], []
        async for item in agen:
            if isinstance(item, VideoFrame) and item.utterance_id == uid:
                first = first or time.perf_counter()
                vis.append(item.viseme)
            elif isinstance(item, AudioChunk) and item.utterance_id == uid:
                audio.append(item.pcm)
            elif isinstance(item, Event) and item.kind == "ended" and item.utterance_id == uid:
                break
        await feeder
        return {"latency_ms": (first - t0) * 1e3, "visemes": np.array(vis),
                "audio": np.concatenate(audio), "repeated": s.repeated,
                "underruns": s.underruns, "forced": s.forced}


def live(engine: Engine, runs: int) -> dict:
    aligner = default_aligner()
    out = {}
    inputs = voices()
    asyncio.run(live_run(engine, inputs[0][1], 99))  # warm-up: decoders, first allocations
    for name, pcm in inputs:
        results = [asyncio.run(live_run(engine, pcm, r)) for r in range(runs)]
        la = LiveAligner(aligner.recognizer)
        whole_live = np.array(la.feed(pcm) + la.finish())
        got = results[0]
        back = decode_audio(_wav(got["audio"], 22050), 16000)
        words = aligner.align(back).visemes()
        forced = aligner.align(back, LIVE_TEXT).visemes()
        n = min(len(got["visemes"]), len(whole_live))
        lags = [best_lag(openness(forced), openness(r["visemes"])) * 40 for r in results]
        m = min(len(got["visemes"]), len(words))
        out[name] = {
            "latency_ms_p50": round(pct([r["latency_ms"] for r in results], 50), 1),
            "latency_ms_p95": round(pct([r["latency_ms"] for r in results], 95), 1),
            "av_offset_ms_median": round(statistics.median(lags), 1),
            "agree_live_whole": round(float((got["visemes"][:n] == whole_live[:n]).mean()), 3),
            "agree_words_whole": round(float((got["visemes"][:m] == words[:m]).mean()), 3),
            "repeated_frames": sum(r["repeated"] for r in results),
            "underrun_frames": sum(r["underruns"] for r in results),
            "forced_frames": sum(r["forced"] for r in results),
        }
        print(f"live audio, {name}: {out[name]}", flush=True)
    return out


def _wav(pcm: np.ndarray, rate: int) -> bytes:
    import io
    import wave

    buf = io.BytesIO()
    with wave.open(buf, "wb") as f:
        f.setnchannels(1)
        f.setsampwidth(2)
        f.setframerate(rate)
        f.writeframes(np.ascontiguousarray(pcm, "<i2").tobytes())
    return buf.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--bundle", type=Path, default=ROOT / "avatars" / "default")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    print(machine_line())
    results: dict = {}
    with Engine(args.bundle, "cpu") as engine:
        engine.tts.synthesize("Warm up.")
        default_aligner().recognizer.words(np.zeros(1600, np.int16))
        for n in (1, 10, 100):
            for whole in (False, True):
                ms = asyncio.run(ttff_long(engine, n, args.runs, whole=whole))
                key = f"ttff_ms_{n}_sentences_{'before' if whole else 'now'}"
                results[key] = {"p50": round(pct(ms, 50), 1), "p95": round(pct(ms, 95), 1)}
                print(f"{key}: {results[key]}", flush=True)
        first, done = asyncio.run(ttff_streamed(engine, args.runs))
        results["ttff_ms_streamed_from_first_word"] = {"p50": round(pct(first, 50), 1),
                                                       "p95": round(pct(first, 95), 1)}
        results["ttff_ms_streamed_from_sentence_end"] = {"p50": round(pct(done, 50), 1),
                                                         "p95": round(pct(done, 95), 1)}
        print(f"streamed text: {results['ttff_ms_streamed_from_first_word']} from the first "
              f"word, {results['ttff_ms_streamed_from_sentence_end']} from the word that ends "
              "the first sentence", flush=True)
        results["live"] = live(engine, args.runs)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
