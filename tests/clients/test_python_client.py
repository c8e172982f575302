"""The Python client and ``avatar-client`` against a real server (tiny bundle)."""

from __future__ import annotations

import asyncio
import re
import threading

import numpy as np
import pytest

from avatar_runtime.media import read_png_sequence, read_video
from clients.python.avatar_client import AvatarClient, StreamClosed
from clients.python.avatar_client.cli import main
from tests.server.conftest import LiveServer, free_port, live_server, make_settings


@pytest.fixture(scope="module")
def server(bundles):
    with live_server(bundles, max_sessions=2) as s:
        yield s


def test_say_to_webm_has_the_frames_and_the_matte(server, tmp_path, capsys):
    out = tmp_path / "hello.webm"
    assert main(["--url", server.url, "say", "Hello there, friend.", "--style", "happy",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    m = re.search(r": (\d+) of (\d+) slots .*: (\d+) fresh, (\d+) repeated .*, (\d+) missing",
                  printed)
    assert m is not None, printed
    slots, expected, fresh, repeated, missing = (int(g) for g in m.groups())
    assert abs(slots - expected) <= 1 and fresh + repeated + missing == slots
    clip = read_video(out)
    assert len(clip.frames) == slots - missing and clip.frames.shape[-1] == 4
    alpha = clip.frames[..., 3]
    assert alpha[:, 0, 0].max() < 40 and alpha[:, 64, 64].min() > 200


def test_say_with_tts_to_frames_and_webm_carries_the_speech(server, tmp_path, capsys):
    frames = tmp_path / "frames"
    assert main(["--url", server.url, "say", "Good morning.", "--tts",
                 "--frames", str(frames)]) == 0
    clip = read_png_sequence(frames)
    assert len(clip.frames) > 20 and clip.audio is not None and clip.audio.duration_s > 0.3
    out = tmp_path / "speech.webm"
    assert main(["--url", server.url, "say", "Good morning.", "--tts", "--out", str(out)]) == 0
    webm = read_video(out)
    assert webm.audio is not None and abs(webm.audio.duration_s - clip.audio.duration_s) < 0.15
    assert np.abs(webm.frames.astype(int) - clip.frames.astype(int)).mean() < 6  # same frames


def test_say_audio_records_the_users_own_voice(server, tmp_path, capsys, speech):
    from tests.speech.conftest import SENTENCE, encode

    mp3 = tmp_path / "answer.mp3"
    mp3.write_bytes(encode(speech.pcm, speech.sample_rate_hz, "mp3"))
    out = tmp_path / "answer.webm"
    assert main(["--url", server.url, "say", "--audio", str(mp3), "--transcript", SENTENCE,
                 "--out", str(out)]) == 0
    clip = read_video(out)
    assert clip.audio is not None and abs(clip.audio.duration_s - speech.duration_s - 0.4) < 0.15
    assert main(["--url", server.url, "say", "--out", str(out)]) == 1
    assert "one of them" in capsys.readouterr().err


def test_avatars_and_stream_commands(server, capsys):
    assert main(["--url", server.url, "avatars"]) == 0
    listing = capsys.readouterr().out
    assert "tiny (default): 128x128 at 25 fps" in listing and "neutral *" in listing
    assert main(["--url", server.url, "stream", "Hello there.", "How are you today?"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("fps ") for line in lines)
    assert lines[-1].startswith("2 utterances, TTFF mean")


def test_errors_are_one_line(server, capsys, tmp_path):
    assert main(["--url", server.url, "say", "Hi.", "--style", "nobody",
                 "--out", str(tmp_path / "x.webm")]) == 1
    assert "422 invalid_request" in capsys.readouterr().err
    assert main(["--url", "http://127.0.0.1:9", "avatars"]) == 1
    assert "cannot reach" in capsys.readouterr().err


def test_reconnect_after_a_server_restart(bundles):
    port = free_port()
    first = LiveServer(make_settings(bundles, port=port, drain_timeout_s=0))
    first.__enter__()
    second: list[LiveServer] = []

    async def go() -> dict:
        async with AvatarClient(first.url) as client:
            session = await client.session(style="happy")
            old = session.id
            first.server.handle_exit(15, None)  # SIGTERM: drain, 1012, exit
            with pytest.raises(StreamClosed) as closed:
                async for _ in session.messages():
                    pass
            assert closed.value.restart and closed.value.error["code"] == "server_draining"
            await asyncio.to_thread(first._thread.join, 30)

            def restart() -> None:
                s = LiveServer(make_settings(bundles, port=port))
                second.append(s.__enter__())

            starter = threading.Thread(target=restart)
            starter.start()  # the client retries while the new server comes up
            await session.reconnect(attempts=40, first_delay_s=0.2, max_delay_s=1.0)
            await asyncio.to_thread(starter.join, 60)
            assert session.id != old and session.ready["type"] == "ready"
            said = await session.say("Back again.")
            got = [p async for p in session.utterance(said["utterance_id"])
                   if not isinstance(p, dict) and p.is_video
                   and p.utterance_id == said["utterance_id"]]
            await session.close()
            return {"said": said, "got": len(got)}

    try:
        result = asyncio.run(go())
        assert abs(result["got"] - result["said"]["frames"]) <= 1
    finally:
        first.__exit__()
        for s in second:
            s.__exit__()


def test_recorder_counts_repeated_and_missing_slots(tmp_path):
    from clients.python.avatar_client.recorder import Recorder
    from clients.python.avatar_client.wire import RGBA, VIDEO, Packet

    rec = Recorder(tmp_path / "frames", 25)
    for pts, repeated in ((10, False), (11, True), (14, False), (15, True)):
        rec.add(Packet(VIDEO, RGBA, repeated, pts, "u", 4, 4, 0, bytes(64)))
    rec.close()
    assert (rec.frames, rec.repeated, rec.missing) == (4, 2, 2)
    # a slot that never came leaves its number out
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [
        "frame_000000.png", "frame_000001.png", "frame_000004.png", "frame_000005.png"]


def test_intensity_goes_with_the_style(server, tmp_path, capsys):
    from clients.python.avatar_client import style

    assert style("happy") == "happy" and style((0.1, 0.2)) == [0.1, 0.2]
    assert style("happy", 0.5) == {"preset": "happy", "intensity": 0.5}
    assert style([0.1, 0.2], 1.5) == {"point": [0.1, 0.2], "intensity": 1.5}
    out = tmp_path / "x.webm"
    assert main(["--url", server.url, "say", "Hi.", "--style", "happy", "--intensity", "0.5",
                 "--out", str(out)]) == 0
    assert len(read_video(out).frames) > 5
    assert main(["--url", server.url, "say", "Hi.", "--style", "happy", "--intensity", "2",
                 "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "422 invalid_request" in err and "intensity" in err
    assert main(["--url", server.url, "say", "Hi.", "--intensity", "0.5", "--out", str(out)]) == 1
    assert "--intensity scales a --style" in capsys.readouterr().err


def test_styles_named_from_an_example(server):
    from clients.python.avatar_client import ClientError

    ref = np.random.default_rng(0).normal(0, 1, (80, 518))

    async def go() -> None:
        async with AvatarClient(server.url) as client:
            made = await client.name_style("tiny", "calm", ref)
            assert made["name"] == "calm" and made["frames"] == 80 and len(made["z_style"]) == 128
            assert [s["name"] for s in (await client.named_styles("tiny"))["styles"]] == ["calm"]
            async with await client.session(style={"preset": "calm", "intensity": 0.5}) as s:
                assert s.ready["type"] == "ready"
            with pytest.raises(ClientError) as short:
                await client.name_style("tiny", "short", ref[:10])
            assert short.value.status == 422 and "too short" in str(short.value)
            await client.forget_style("tiny", "calm")
            with pytest.raises(ClientError) as gone:
                await client.forget_style("tiny", "calm")
            assert gone.value.status == 404

    asyncio.run(go())
