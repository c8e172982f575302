"""``avatar bench``: the runtime's speed on this machine, beside a reference path in the same run.

Figures (``--json``: one object with these keys):

* ``stage_ms``: ms per frame of each stage, one frame at a time with nothing beside it: ``text``
  (frontend, spread over the utterance's frames), ``animation`` (the track: animation net,
  priors, motion, blends), ``decode`` (face decoders), ``raster``, ``refine`` (neural renderer)
  and ``encode`` (the offline WebM VP8 writer with alpha); the sessions pipeline decode + raster
  beside refine, so their frame time is less than the sum;
* ``fps_single``: frames per second of one unpaced session (everything but encode);
* ``fps_aggregate_2``: frames per second of two unpaced sessions on one engine, together;
* ``ttff_ms_p50`` / ``ttff_ms_p95``: ``say()`` to the utterance's first frame, in a paced session
  that is idling, over ``--ttff-runs`` utterances;
* ``realtime``: the share of slots without a fresh image (repeated because rendering ran late,
  or lost on the way: slots are counted by pts) in 1 and 2 paced sessions saying the same text,
  after their first second;
* ``av_sync_ms_max``: the largest gap between a viseme's onset in the video and its phoneme's
  onset in the TTS audio, in a TTS utterance as the session emits them;
* ``peak_rss_mb``, ``machine`` (CPU, cores, GL renderer, ORT version and providers);
* ``reference``: the same figures with the paper-profile U-Net as the refine stage;
* ``realtime_streams``, ``sessions_at_30pct``, ``cpu_ms_per_frame`` (``speaking``, ``idle``),
  ``tier`` and ``capacity`` (``avatar_runtime/bench_capacity.py``), and ``baseline``: the same
  capacity figures on today's path before the capacity work (full tier, idle rendered live).

Benchmarks time; tests never do. Run it on a quiet machine.
"""

from __future__ import annotations

import asyncio
import json
import os
import platform
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from avatar_runtime.session import AudioChunk, AvatarSession, Engine, Event, VideoFrame
from avatar_runtime.session.capacity import calibrate, cpu_model

SENTENCES = (
    "Hello, I am your assistant. How can I help you today?",
    "The weather in Lisbon is sunny, with a light breeze from the west.",
    "Your meeting with the design team starts at half past three.",
    "I found three restaurants nearby that are open until midnight.",
)
TTFF_TEXT = "Sure, one moment."


def machine(engine: Engine) -> dict[str, Any]:
    import onnxruntime as ort

    assert engine.raster is not None
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "gl_renderer": engine.raster.renderer,
            "ort_version": ort.__version__, "ort_providers": ort.get_available_providers(),
            "profile": engine.profile.name, "size": list(engine.size),
            "python": platform.python_version()}


def _long_text(seconds: float) -> str:
    words, text = 0.0, []
    while words < seconds * 2.6:  # about 2.6 words per second at rate 1
        s = SENTENCES[len(text) % len(SENTENCES)]
        text.append(s)
        words += len(s.split())
    return " ".join(text)


async def _drain(session: AvatarSession, uid: str) -> list[Any]:
    """The frames, audio and events of utterance ``uid``, up to its end."""
    items = []
    async for item in session.frames():
        if getattr(item, "utterance_id", None) == uid:
            items.append(item)
        if isinstance(item, Event) and item.utterance_id == uid and item.kind != "started":
            break
    return items


async def _fps(engine: Engine, sessions: int, text: str) -> float:
    """Frames per second over all of ``sessions`` unpaced sessions saying ``text``."""
    async def one(seed: int) -> int:
        async with AvatarSession(engine, realtime=False, seed=seed) as s:
            uid = await s.say(text)
            return sum(isinstance(i, VideoFrame) for i in await _drain(s, uid))

    t0 = time.perf_counter()
    counts = await asyncio.gather(*(one(k) for k in range(sessions)))
    return sum(counts) / (time.perf_counter() - t0)


SETTLE_FRAMES = 25
"""Frames of a paced session not counted as late: the first second fills the pipeline."""


async def _realtime(engine: Engine, sessions: int, text: str) -> float:
    """Share of the slots of ``sessions`` paced sessions saying ``text``, after their first
    ``SETTLE_FRAMES``, that showed no fresh image: repeated, or never reached the reader (a slot
    is counted by pts, so a frame lost on the way counts too)."""
    async def one(seed: int) -> tuple[int, int]:
        async with AvatarSession(engine, realtime=True, seed=seed) as s:
            uid = await s.say(text)
            frames = [i for i in await _drain(s, uid) if isinstance(i, VideoFrame)]
            frames = frames[SETTLE_FRAMES:]
            if not frames:
                return 0, 0
            slots = frames[-1].pts - frames[0].pts + 1
            return slots - sum(not f.repeated for f in frames), slots

    results = await asyncio.gather(*(one(k) for k in range(sessions)))
    return sum(r for r, _ in results) / max(1, sum(n for _, n in results))


async def _ttff(engine: Engine, runs: int) -> list[float]:
    out = []
    async with AvatarSession(engine, realtime=True, seed=3) as s:
        frames = s.frames()
        rng = np.random.default_rng(0)
        for _ in range(runs):
            # let it idle a random part of a frame period so say() lands anywhere in the cycle
            t_end = time.perf_counter() + 0.3 + float(rng.uniform(0, 0.04))
            async for item in frames:
                if time.perf_counter() >= t_end and isinstance(item, VideoFrame):
                    break
            said = time.perf_counter()
            uid = await s.say(TTFF_TEXT)
            async for item in frames:
                if isinstance(item, VideoFrame) and item.utterance_id == uid:
                    out.append((time.perf_counter() - said) * 1e3)
                    await s.interrupt(uid)
                    break
        await frames.aclose()
    return out


async def _av_sync(engine: Engine) -> float:
    """Largest |video viseme onset - audio phoneme onset| in ms, in one TTS utterance."""
    from avatar_runtime.text.timings import phonemes_to_visemes

    async with AvatarSession(engine, realtime=False, seed=5) as s:
        uid = await s.say({"text": SENTENCES[0], "tts": True})
        speech = s.timelines[uid].speech
        items = await _drain(s, uid)
    video = [i for i in items if isinstance(i, VideoFrame)]
    audio = [i for i in items if isinstance(i, AudioChunk)]
    if not audio:
        raise RuntimeError("the TTS utterance produced no audio")
    audio_t0 = audio[0].pts / engine.fps  # when the first sample plays, on the video clock
    assert speech is not None
    # Visemes of at least one frame always show (frame-centre sampling); shorter ones may not.
    onsets = [audio_t0 + v.start_s for v in phonemes_to_visemes(speech.phonemes)[1:]
              if v.end_s - v.start_s >= 1.0 / engine.fps]
    changes = [f.pts / engine.fps for a, f in zip(video, video[1:], strict=False)
               if f.viseme != a.viseme]
    if not changes or not onsets:
        raise RuntimeError("the TTS utterance shows no viseme change")
    return max(min(abs(c - o) for c in changes) for o in onsets) * 1e3


def _stage_ms(engine: Engine, text: str) -> dict[str, float]:
    """ms per frame of each stage, run one after another (no pipelining) on ``text``."""
    from avatar_runtime.media import open_writer
    from avatar_runtime.session.track import Track
    from avatar_runtime.session.utterance import Utterance, resolve_timeline

    t0 = time.perf_counter()
    timeline = resolve_timeline(Utterance(text=text), engine.frontend)
    n = len(timeline.visemes)
    text_ms = (time.perf_counter() - t0) * 1e3 / n
    z = engine.z_style(None)
    track = Track(engine.animator, z, motion=engine.motion, seed=0, fps=engine.fps)
    track.play_now("bench", timeline, z[None], [0.0])
    t0 = time.perf_counter()
    params = np.stack([f.params for f in track.advance(n)])
    anim_ms = (time.perf_counter() - t0) * 1e3 / n
    engine.times.reset()
    frames = [engine.render(params[i : i + 1]) for i in range(n)]
    stages = engine.times.per_frame()
    with tempfile.TemporaryDirectory() as tmp, \
            open_writer(Path(tmp) / "bench.webm", size=engine.size, fps=engine.fps) as out:
        t0 = time.perf_counter()
        for f in frames:
            out.write(f)
        encode_ms = (time.perf_counter() - t0) * 1e3 / n
    return {"text": text_ms, "animation": anim_ms, **stages, "encode": encode_ms}


def measure(engine: Engine, *, seconds: float, ttff_runs: int) -> dict[str, Any]:
    """Every figure of the module docstring for ``engine`` (reference excluded)."""
    text = _long_text(seconds)
    engine.render(np.zeros((1, 518), np.float32))  # warm up the ORT sessions
    stage = _stage_ms(engine, SENTENCES[1])
    fps1 = asyncio.run(_fps(engine, 1, text))
    fps2 = asyncio.run(_fps(engine, 2, text))
    rt1 = asyncio.run(_realtime(engine, 1, text))
    rt2 = asyncio.run(_realtime(engine, 2, text))
    ttff = asyncio.run(_ttff(engine, ttff_runs))
    return {
        "fps_single": round(fps1, 2), "fps_aggregate_2": round(fps2, 2),
        "ttff_ms_p50": round(float(np.percentile(ttff, 50)), 1),
        "ttff_ms_p95": round(float(np.percentile(ttff, 95)), 1),
        "stage_ms": {k: round(v, 2) for k, v in stage.items()},
        "realtime": {"repeated_frac_1": round(rt1, 4), "repeated_frac_2": round(rt2, 4)},
    }


def run_bench(args) -> int:
    """``avatar bench``; returns the exit status."""
    if not args.no_reference and not Path(args.reference).is_file():
        from avatar_runtime.errors import AvatarError

        raise AvatarError(f"no reference U-Net at {args.reference}: build it with 'python -m "
                          "exporters reference-unet' (needs the train and export extras), or "
                          "pass --no-reference")
    t0 = time.perf_counter()
    with Engine(args.bundle, "cpu") as engine:
        calibrate(engine)  # the tier this machine holds, as the server picks it
        result: dict[str, Any] = {"bundle": str(args.bundle), "machine": machine(engine),
                                  "stage_tier": engine.tier}
        result.update(measure(engine, seconds=args.seconds, ttff_runs=args.ttff_runs))
        result["av_sync_ms_max"] = round(asyncio.run(_av_sync(engine)), 1)
        if not args.no_capacity:
            from avatar_runtime.bench_capacity import capacity_figures

            fig = capacity_figures(engine, str(args.bundle), baseline=not args.no_baseline)
            result.update({k: fig["ours"][k] for k in (
                "tier", "realtime_streams", "sessions_at_30pct", "cpu_ms_per_frame", "capacity",
                "fresh_at_n_streams", "fresh_at_n_sessions_30pct", "ttff_ms_p50_30pct",
                "ttff_ms_p95_30pct")})
            if "baseline" in fig:
                result["baseline"] = fig["baseline"]
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    if not args.no_reference:
        with Engine(args.bundle, "cpu", renderer=args.reference) as ref:
            result["reference"] = {"renderer": "paper-profile U-Net (5 levels, 64 filters, "
                                   "factor 4), untrained weights", **measure(
                                       ref, seconds=min(args.seconds, 3.0),
                                       ttff_runs=max(3, args.ttff_runs // 4))}
    result["seconds"] = round(time.perf_counter() - t0, 1)
    if args.markdown is not None:
        Path(args.markdown).write_text(markdown(result))
    if args.json:
        print(json.dumps(result))
    else:
        print(markdown(result), end="")
    return 0


def markdown(r: dict[str, Any]) -> str:
    """The results table of ``docs/performance.md``."""
    ref = r.get("reference")
    rows = [("single-stream fps (unpaced)", "fps_single"), ("aggregate fps, 2 sessions",
            "fps_aggregate_2"), ("TTFF p50 (ms)", "ttff_ms_p50"), ("TTFF p95 (ms)", "ttff_ms_p95")]
    head = (f"| figure | ours (cpu profile, {r.get('stage_tier', 'full')} tier) |"
            + (" reference (paper U-Net) |" if ref else ""))
    lines = [head, "|---|---|" + ("---|" if ref else "")]
    for label, key in rows:
        lines.append(f"| {label} | {r[key]} |" + (f" {ref[key]} |" if ref else ""))
    for stage, ms in r["stage_ms"].items():
        lines.append(f"| {stage} ms/frame | {ms} |" + (f" {ref['stage_ms'][stage]} |" if ref
                                                         else ""))
    for key, label in (("repeated_frac_1", "late (repeated) frames, 1 paced session"),
                       ("repeated_frac_2", "late (repeated) frames, 2 paced sessions")):
        lines.append(f"| {label} | {r['realtime'][key]:.1%} |"
                     + (f" {ref['realtime'][key]:.1%} |" if ref else ""))
    m = r["machine"]
    if "realtime_streams" in r:
        from avatar_runtime.bench_capacity import capacity_markdown

        lines += ["", capacity_markdown({"ours": r, "baseline": r.get("baseline")}).rstrip()]
    lines += ["", f"A/V sync (largest viseme-onset gap, TTS): {r['av_sync_ms_max']} ms. "
              f"Peak RSS: {r['peak_rss_mb']} MB.", "",
              f"Machine: {m['cpu']}, {m['cores']} cores, GL {m['gl_renderer']}, onnxruntime "
              f"{m['ort_version']} ({', '.join(m['ort_providers'])}), profile {m['profile']} "
              f"{m['size'][0]}x{m['size'][1]}, python {m['python']}."]
    return "\n".join(lines) + "\n"
