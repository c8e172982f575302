"""Utterances that grow while they play: long text, streamed text and live audio."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from avatar_runtime.errors import ParameterError
from avatar_runtime.session import AudioChunk, AvatarSession, Event, VideoFrame
from avatar_runtime.session.growing import GrowingClip
from avatar_runtime.speech.decode import resample
from avatar_runtime.text.visemes import SIL

LONG = ("Good morning. Your parcel arrived at nine. It was left by the front door. "
        "Please let me know if anything is missing.")


def test_clip_grows_underruns_in_silence_and_ends(animator):
    z = np.zeros(128, np.float32)
    clip = GrowingClip(animator, z, None, fps=25, rate_hz=22050, max_frames=200)
    clip.append(np.full(10, 5), np.full(10 * 882, 7, np.int16))
    assert len(clip) > 10**6  # open: no end yet
    params = np.stack([clip.frame(None, t) for t in range(10)])
    assert params.shape == (10, 518) and np.isfinite(params).all()
    assert (clip.audio(3) == 7).all() and len(clip.audio(3)) == 882
    late = clip.frame(None, 12)  # frames 10-12 have not arrived: silence
    assert np.isfinite(late).all() and clip.underruns == 3 and clip.write == 13
    assert not clip.audio(11).any() and clip.visemes[11] == SIL
    start = clip.append(np.full(5, 9), np.full(3 * 882, 1, np.int16))  # short pcm: padded
    assert start == 13 and clip.audio(13).all() and not clip.audio(17).any()
    clip.finish()
    assert len(clip) == 18
    with pytest.raises(ParameterError, match="ended"):
        clip.append(np.full(2, 5))
    full = GrowingClip(animator, z, None, fps=25, rate_hz=0, max_frames=20)
    with pytest.raises(ParameterError, match="more than"):
        full.append(np.full(21, 5))
    assert full.audio(0) is None


def test_a_grown_clip_moves_like_the_whole_utterance(animator):
    """Fed all at once, the clip's mouth follows the whole-utterance animation closely."""
    rng = np.random.default_rng(0)
    vis = np.repeat(rng.integers(0, 15, 20), 4)
    vis[:5] = vis[-5:] = SIL
    z = np.zeros(128, np.float32)
    whole = animator.whole(vis, z)
    clip = GrowingClip(animator, z, None, fps=25, rate_hz=0, max_frames=len(vis))
    clip.append(vis)
    clip.finish()
    got = np.stack([clip.frame(None, t) for t in range(len(vis))])
    err = np.abs(got[:, :256] - whole[:, :256]).mean()
    assert err < 0.1 * np.abs(whole[:, :256]).mean(), err


async def collect(s: AvatarSession, stop_uid: list[str]) -> tuple[list, list, list]:
    video, audio, events = [], [], []
    async for item in s.frames():
        if isinstance(item, Event):
            events.append(item)
            if item.kind in ("ended", "interrupted") and item.utterance_id in stop_uid:
                break
        elif isinstance(item, AudioChunk):
            audio.append(item)
        elif isinstance(item, VideoFrame):
            video.append(item)
    return video, audio, events


def test_long_text_plays_sentence_by_sentence(engine):
    async def run():
        async with AvatarSession(engine, realtime=False, seed=1) as s:
            uid = await s.say(LONG)
            video, audio, events = await collect(s, [uid])
            tl = s.timelines[uid]
            return uid, video, audio, events, tl

    uid, video, audio, events, tl = asyncio.run(run())
    mine = [f for f in video if f.utterance_id == uid]
    kinds = [e.kind for e in events if e.utterance_id == uid]
    assert kinds == ["started", "ended"]  # one utterance, however many sentences
    assert len(mine) == len(tl.visemes) and tl.text.count(".") >= 3
    assert [f.viseme for f in mine] == tl.visemes.tolist()
    said = [a for a in audio if a.utterance_id == uid]
    assert len(said) == len(mine) and {len(a.pcm) for a in said} == {882}
    assert sum(int(np.abs(a.pcm).max() > 1000) for a in said) > len(said) // 3


def test_streamed_text_starts_at_the_first_sentence(engine):
    async def run():
        async with AvatarSession(engine, realtime=False, seed=2) as s:
            uid = await s.say({"text": "Hello", "more": True})
            reader = asyncio.ensure_future(collect(s, [uid]))
            await asyncio.sleep(0)
            assert s.track.current.kind == "idle" and not s.track.queue  # no sentence yet
            await s.append(uid, " there. How are")
            assert s.track.queue or s.track.current.uid == uid  # the first one is queued
            await s.append(uid, " you today?")
            with pytest.raises(ParameterError, match="no open text utterance"):
                await s.append("nope", "x")
            tl = await s.end(uid)
            with pytest.raises(ParameterError, match="no open utterance"):
                await s.end(uid)
            video, _, events = await reader
            return uid, video, events, tl

    uid, video, events, tl = asyncio.run(run())
    assert tl.text == "Hello there. How are you today?"
    assert [e.kind for e in events if e.utterance_id == uid] == ["started", "ended"]
    assert len([f for f in video if f.utterance_id == uid]) == len(tl.visemes)


def test_an_underrun_is_in_the_utterances_timeline(engine):
    """Paced, with the second part late: the silence played meanwhile belongs to the utterance,
    so its timeline (the frames ``complete`` reports) is what played."""
    async def run():
        async with AvatarSession(engine, realtime=True, seed=2) as s:
            uid = await s.say({"text": "Hello there.", "more": True})
            reader = asyncio.ensure_future(collect(s, [uid]))
            await s.wait_started(uid, 10)
            await asyncio.sleep(2.5)  # longer than the first sentence: it runs dry
            await s.append(uid, " How are you?")
            tl = await s.end(uid)
            video, _, _ = await reader
            return uid, video, tl, s.underruns

    uid, video, tl, underruns = asyncio.run(run())
    assert underruns > 0
    assert len([f for f in video if f.utterance_id == uid]) == len(tl.visemes)


def test_live_audio_plays_the_users_audio_in_sync(engine, speech):
    pcm16 = resample(speech.pcm, speech.sample_rate_hz, 16000)

    async def run(chunk: int):
        async with AvatarSession(engine, realtime=False, seed=3) as s:
            uid = await s.open_audio("pcm_s16le", 16000)
            reader = asyncio.ensure_future(collect(s, [uid]))
            for i in range(0, len(pcm16), chunk):
                await s.feed_audio(uid, pcm16[i:i + chunk].tobytes())
            tl = await s.end(uid)
            video, audio, events = await reader
            return uid, video, audio, events, tl

    uid, video, audio, events, tl = asyncio.run(run(320))
    mine = [f for f in video if f.utterance_id == uid]
    said = [a for a in audio if a.utterance_id == uid]
    assert [e.kind for e in events if e.utterance_id == uid] == ["started", "ended"]
    assert len(mine) == len(said) == len(tl.visemes)
    assert abs(len(tl.visemes) - (speech.duration_s * 25 + 5)) <= 2  # the audio + trail
    got = np.concatenate([a.pcm for a in said]).astype(np.float32)
    ref = resample(speech.pcm, speech.sample_rate_hz, 22050).astype(np.float32)
    n = min(len(ref), len(got)) - 2000
    corr = np.corrcoef(ref[:n], got[:n])[0, 1]  # the user's own audio, from frame 0
    assert corr > 0.9, corr
    assert max(tl.visemes) > 0
    # chunk boundaries change nothing: the aligner reads fixed blocks whatever arrives
    assert asyncio.run(run(1234))[4].visemes.tolist() == tl.visemes.tolist()


def test_interrupting_open_and_long_utterances(engine, speech):
    async def run():
        async with AvatarSession(engine, realtime=False, seed=4) as s:
            uid = await s.say({"text": "One. Two", "more": True})
            live = await s.open_audio("pcm_s16le", 16000)
            stopped = await s.interrupt()
            assert set(stopped) >= {uid, live}
            with pytest.raises(ParameterError):
                await s.append(uid, "three.")
            with pytest.raises(ParameterError):
                await s.feed_audio(live, b"\0\0" * 320)
            assert not s._feeds
            long, rest = await s.begin(LONG)  # queued at its first sentence
            assert not rest.done() and await s.interrupt(long) == [long]
            await rest  # the later sentences stop; the timeline has what was spoken
            assert len(s.timelines[long].visemes) < 100 and "." in s.timelines[long].text

    asyncio.run(run())


def test_motion_latents_are_drawn_in_blocks_as_the_clip_grows(animator, motion, monkeypatch):
    import avatar_runtime.session.growing as growing

    monkeypatch.setattr(growing, "MOTION_BLOCK", 64)
    z = np.zeros(128, np.float32)
    rng = np.random.default_rng(0)
    clip = GrowingClip(animator, z, lambda n: motion.latents(z, n, rng), fps=25, rate_hz=0,
                       max_frames=1000)
    clip.append(np.full(300, SIL))
    pose = np.stack([clip.frame(None, t)[512:] for t in range(300)])
    assert len(clip.motion[1]) * 16 >= 300 and np.isfinite(pose).all()
    steps = np.abs(np.diff(pose, axis=0)).max(axis=1)
    assert steps.max() < 5 * np.median(steps) + 1e-3  # no jump where the blocks join


def test_an_open_utterance_that_starves_ends_by_itself(engine, monkeypatch):
    import avatar_runtime.session.growing as growing

    monkeypatch.setattr(growing, "OPEN_TIMEOUT_S", 0.3)

    async def run():
        async with AvatarSession(engine, seed=5) as s:  # paced: the wait has a deadline
            uid = await s.say({"text": "Hi.", "more": True})
            _, _, events = await asyncio.wait_for(collect(s, [uid]), 20)
            assert [e.kind for e in events if e.utterance_id == uid] == ["started", "ended"]
            assert s.track.current.kind == "idle"
            with pytest.raises(ParameterError, match="has ended"):
                await s.append(uid, " More.")
            tl = await s.end(uid)  # closing it is still allowed and reports what played
            assert tl.text == "Hi."

    asyncio.run(run())
