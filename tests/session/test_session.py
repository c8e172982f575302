"""``AvatarSession`` end to end on the default bundle (GL): frames, events, audio, interrupts,
pacing on a pts clock, late frames repeated instead of drifting, and closing."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from avatar_runtime.errors import AvatarError, ParameterError
from avatar_runtime.session import AudioChunk, AvatarSession, Event, VideoFrame

pytestmark = pytest.mark.gl

TEXT = "Hello, I am your assistant."


async def _until_end(session: AvatarSession, uid: str, extra: int = 0) -> list:
    items, left = [], None
    async for item in session.frames():
        items.append(item)
        if isinstance(item, Event) and item.utterance_id == uid and item.kind != "started":
            left = extra
        if left is not None and isinstance(item, VideoFrame):
            if left == 0:
                break
            left -= 1
    return items


def test_text_in_frames_out(engine) -> None:
    async def run():
        async with AvatarSession(engine, realtime=False, seed=0) as s:
            uid = await s.say({"text": TEXT, "tts": False})  # the text frontend's timings
            return uid, await _until_end(s, uid, extra=30)

    uid, items = asyncio.run(run())
    video = [i for i in items if isinstance(i, VideoFrame)]
    mine = [f for f in video if f.utterance_id == uid]
    duration = engine.frontend.run(TEXT, lead_s=0.2, trail_s=0.2).duration_s
    assert abs(len(mine) - round(duration * 25)) <= 1
    assert [f.pts for f in video] == list(range(video[0].pts, video[0].pts + len(video)))
    events = [(i.kind, i.pts) for i in items if isinstance(i, Event)]
    assert events[0] == ("started", mine[0].pts) and events[1] == ("ended", mine[-1].pts + 1)
    frame = mine[len(mine) // 2]
    assert frame.rgba.shape == (256, 256, 4) and frame.rgba.dtype == np.uint8
    # clear background, opaque face (the U-Net leaves a speck of up to 30/255 on the corner pixel)
    assert frame.matte[4, 4] == 0 and frame.matte[128, 128] == 255
    assert not any(f.repeated for f in video)
    # the pixels of the mouth move while it speaks and less in the idle after it (idle's head
    # motion and blinks move them too: 1.2-2.0 mean change per frame over 120 idle frames)
    mouth = lambda fs: np.stack([f.rgba[140:175, 96:160, :3] for f in fs]).astype(float)  # noqa: E731
    speaking = [f for f in mine if f.viseme != 0]
    idle = [f for f in video if f.utterance_id is None and f.pts > mine[-1].pts + 8]
    motion = lambda fs: np.abs(np.diff(mouth(fs), axis=0)).mean()  # noqa: E731
    assert len(idle) > 10 and motion(speaking) > 2 * motion(idle)


def test_tts_audio_follows_the_frames(engine) -> None:
    async def run():
        async with AvatarSession(engine, realtime=False, seed=0) as s:
            uid = await s.say({"text": TEXT, "tts": True})
            return s.timelines[uid].speech, await _until_end(s, uid)

    speech, items = asyncio.run(run())
    audio = [i for i in items if isinstance(i, AudioChunk)]
    video = {i.pts: i for i in items if isinstance(i, VideoFrame)}
    mine = [v for v in video.values() if v.utterance_id == audio[0].utterance_id]
    assert [a.pts for a in audio] == [v.pts for v in mine]  # a chunk with every frame
    rate = audio[0].sample_rate_hz
    assert all(len(a.pcm) == rate // 25 for a in audio)  # the last one padded too
    pcm = np.concatenate([a.pcm for a in audio])
    lead = 5 * rate // 25  # the 0.2 s lead is silence, then the speech, then silence
    assert not pcm[:lead].any() and not pcm[lead + len(speech.pcm):].any()
    np.testing.assert_array_equal(pcm[lead:lead + len(speech.pcm)], speech.pcm)


def test_interrupt_stops_within_two_frames(engine) -> None:
    """No frame of an interrupted utterance is made later than 2 frames after interrupt();
    frames made before it may still be queued for a slow reader."""
    async def run():
        async with AvatarSession(engine, realtime=True, seed=1) as s:
            uid = await s.say("This is a long sentence that will not be finished today.")
            seen, cut, out = 0, None, []
            async for item in s.frames():
                if not isinstance(item, VideoFrame):
                    continue
                out.append(item)
                seen += item.utterance_id == uid
                if seen == 10 and cut is None:
                    assert await s.interrupt(uid) == [uid]
                    cut = s.track.cursor  # the next frame the track makes
                if cut is not None and item.pts > cut + 10:
                    return uid, cut, out

    uid, cut, out = asyncio.run(run())
    assert [f.utterance_id for f in out if f.pts >= cut + 2] == [None] * sum(
        f.pts >= cut + 2 for f in out)
    assert max(f.pts for f in out if f.utterance_id == uid) < cut + 2


def test_realtime_frames_are_never_early(engine) -> None:
    async def run():
        loop = asyncio.get_running_loop()
        async with AvatarSession(engine, realtime=True, seed=2) as s:
            out = []
            async for item in s.frames():
                if isinstance(item, VideoFrame):
                    out.append((item.pts, loop.time() - s.clock_start))
                    if len(out) == 15:
                        return out

    out = asyncio.run(run())
    assert [k for k, _ in out] == list(range(15))
    assert all(t >= k / 25 for k, t in out)


def test_late_pipeline_repeats_frames_instead_of_drifting(bundle) -> None:
    from avatar_runtime.session import Engine

    class Slow(Engine):
        def refine(self, raster):
            time.sleep(0.09)  # 2.25 frame periods per frame
            return super().refine(raster)

    async def run(engine):
        async with AvatarSession(engine, realtime=True, seed=3) as s:
            uid = await s.say({"text": TEXT, "tts": False})
            t0 = time.perf_counter()
            items = await _until_end(s, uid)
            return uid, items, time.perf_counter() - t0

    with Slow(bundle, "cpu") as slow:
        uid, items, seconds = asyncio.run(run(slow))
    video = [i for i in items if isinstance(i, VideoFrame)]
    mine = [f for f in video if f.utterance_id == uid]
    duration = slow.frontend.run(TEXT, lead_s=0.2, trail_s=0.2).duration_s
    assert abs(len(mine) - round(duration * 25)) <= 1  # the utterance keeps its length
    assert sum(f.repeated for f in video) > len(video) / 3
    assert [f.pts for f in video] == list(range(video[0].pts, video[0].pts + len(video)))
    # no drift: rendering every frame would take 2.25 x the duration; repeats keep it on time
    assert seconds < 1.5 * duration


def test_a_render_slower_than_its_slot_never_bursts_the_slots_it_missed(bundle) -> None:
    """Each slot leaves on its clock: a render 7 periods long makes repeats at their slots, not
    a burst behind the next rendered frame, and its image still shows once it comes back."""
    from avatar_runtime.session import Engine

    class Slower(Engine):
        def refine(self, raster):
            time.sleep(0.28)
            return super().refine(raster)

    async def run(engine):
        async with AvatarSession(engine, realtime=True, seed=3) as s:
            uid = await s.say({"text": TEXT, "tts": False})
            late, video = [], []
            async for item in s.frames():
                if isinstance(item, VideoFrame):
                    late.append(asyncio.get_running_loop().time()
                                - (s.clock_start + item.pts / 25))
                    video.append(item)
                if isinstance(item, Event) and item.utterance_id == uid \
                        and item.kind == "ended":
                    return video, late

    with Slower(bundle, "cpu") as slow:
        video, late = asyncio.run(run(slow))
    assert [f.pts for f in video] == list(range(video[0].pts, video[0].pts + len(video)))
    fresh = [f for f in video[1:] if not f.repeated]
    assert 3 <= len(fresh) < len(video) / 3  # about one fresh image per render
    # the old loop released a late render and the slots behind it at once, 0.28 s late; the
    # first second is the first render's own wait (the clock starts with the reader)
    assert max(late[25:]) < 0.1

def test_bad_input_is_refused_and_the_session_goes_on(engine) -> None:
    async def run():
        async with AvatarSession(engine, realtime=False, seed=0) as s:
            for bad in ({}, {"text": "hi", "visemes": []}, {"phonemes": "nope"},
                        {"text": "hi", "style": "no-such-preset"},
                        {"visemes": [{"viseme": "PP", "start_s": 0.2, "end_s": 0.1}]},
                        {"text": "hi", "style": {"z_style": [0.0] * 3}},
                        {"text": "hi", "style": {"keyframes": [
                            {"t_s": 1.0, "preset": "sad"}, {"t_s": 0.0, "preset": "happy"}]}}):
                with pytest.raises(AvatarError):
                    await s.say(bad)
            uid = await s.say({"phonemes": [{"phoneme": "HH", "start_s": 0.0, "end_s": 0.1},
                                            {"phoneme": "AY1", "start_s": 0.1, "end_s": 0.4}],
                               "style": {"point": [0.0, 0.0]}})
            items = await _until_end(s, uid)
            return uid, items

    uid, items = asyncio.run(run())
    assert sum(isinstance(i, VideoFrame) and i.utterance_id == uid for i in items) == 20


def test_closed_session_refuses_work(engine) -> None:
    async def run():
        s = AvatarSession(engine, realtime=False)
        await s.aclose()
        with pytest.raises(AvatarError, match="closed"):
            await s.say("hi")
        await s.aclose()  # twice is fine

    asyncio.run(run())
    with pytest.raises(ParameterError, match="style"):
        AvatarSession(engine, style={"preset": "x", "point": [0, 0]})


def test_a_reader_that_never_reads_stops_the_session(engine) -> None:
    async def run():
        async with AvatarSession(engine, realtime=False, seed=0, max_video_queue=10**6) as s:
            s.max_backlog = 40  # frames pile up, as with a reader that went away
            reader = s.frames()
            await reader.__anext__()  # it read once, then stopped reading
            await s.say(TEXT)
            await asyncio.wait_for(s._task, 60)  # the producer stops on the overflow
            assert s.error is not None
            with pytest.raises(AvatarError, match="stopped after an error"):
                await s.say(TEXT)
            with pytest.raises(AvatarError, match="behind"):
                async for _ in reader:
                    pass

    asyncio.run(run())


def test_an_utterance_said_before_the_reader_waits_for_it(engine) -> None:
    """The clock starts with the reader: nothing is rendered, dropped or queued before it."""
    async def run():
        async with AvatarSession(engine, seed=0) as s:
            uid = await s.say(TEXT)
            await asyncio.sleep(0.3)
            assert s._task is None and s.clock_start is None
            frames = []
            async for item in s.frames():
                if isinstance(item, VideoFrame):
                    frames.append(item)
                    if len(frames) == 3:
                        break
            assert frames[0].pts == 0 and frames[0].utterance_id == uid and s.dropped == 0

    asyncio.run(run())


def test_two_sessions_share_an_engine_and_close_apart(engine) -> None:
    """Two sessions on one engine: closing one mid-utterance leaves the other whole."""
    async def run():
        a = AvatarSession(engine, realtime=False, seed=1)
        b = AvatarSession(engine, realtime=False, seed=2)
        uid_a, uid_b = await a.say(TEXT), await b.say(TEXT)

        async def read_a() -> int:
            n = 0
            async for item in a.frames():
                n += isinstance(item, VideoFrame) and item.utterance_id == uid_a
                if n == 10:
                    await a.aclose()  # from inside its own reader
            return n

        n_a, items_b = await asyncio.gather(read_a(), _until_end(b, uid_b))
        await b.aclose()
        return n_a, uid_b, items_b, len(b.timelines[uid_b].visemes)

    n_a, uid_b, items_b, frames_b = asyncio.run(run())
    assert 10 <= n_a <= 12
    mine = [i for i in items_b if isinstance(i, VideoFrame) and i.utterance_id == uid_b]
    assert len(mine) == frames_b


def test_intensity_zero_is_neutral_and_one_is_the_preset_on_the_runtime_path(engine) -> None:
    """Frame for frame, with the same seed: intensity 0 renders the neutral preset, intensity 1
    the preset itself, and 0.5 another style (the offset from neutral, halved)."""

    async def frames(style) -> np.ndarray:
        async with AvatarSession(engine, realtime=False, seed=0) as s:
            uid = await s.say({"text": "Hello there.", "tts": False, "style": style})
            items = await _until_end(s, uid)
        return np.stack([i.rgba for i in items
                         if isinstance(i, VideoFrame) and i.utterance_id == uid])

    async def run() -> dict:
        styles = {"neutral": "neutral", "angry": "angry",
                  "angry@0": {"preset": "angry", "intensity": 0.0},
                  "angry@1": {"preset": "angry", "intensity": 1.0},
                  "angry@0.5": {"preset": "angry", "intensity": 0.5}}
        return {k: await frames(v) for k, v in styles.items()}

    got = asyncio.run(run())
    assert np.array_equal(got["angry@0"], got["neutral"])
    assert np.array_equal(got["angry@1"], got["angry"])
    assert not np.array_equal(got["angry"], got["neutral"])
    # halfway is another style (not a pixel midpoint: the motion bank picks its head motion by
    # the nearest z_style)
    assert not np.array_equal(got["angry@0.5"], got["neutral"])
    assert not np.array_equal(got["angry@0.5"], got["angry"])
