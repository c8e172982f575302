"""Speech in over REST: base64 and multipart audio, its alignment, bad audio as 4xx, voice by
default, and the user's own audio streamed back in sync."""

from __future__ import annotations

import asyncio
import base64

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from tests.server.conftest import connect, live_server, make_settings, new_session, read_until
from tests.speech.conftest import SENTENCE, encode


@pytest.fixture(scope="module")
def client(bundles):
    settings = make_settings(bundles, max_sessions=3, max_body_bytes=4096,
                             max_audio_bytes=400_000, max_utterance_s=10.0,
                             sessions_per_minute_per_key=1000)
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture(scope="module")
def wav(speech) -> bytes:
    return encode(speech.pcm, speech.sample_rate_hz, "wav")


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def session(client) -> str:
    r = client.post("/v1/sessions", json={})
    assert r.status_code == 201, r.text
    return r.json()["session_id"]


def test_audio_with_and_without_transcript(client, speech, wav):
    sid = session(client)
    with_text = client.post(f"/v1/sessions/{sid}/say",
                            json={"audio": b64(wav), "transcript": SENTENCE})
    assert with_text.status_code == 200, with_text.text
    body = with_text.json()
    assert body["alignment"] in ("sphinx", "warp") and body["transcript"] == SENTENCE
    # lead + the audio + trail, one viseme per frame, silence at both ends
    assert body["frames"] == len(body["visemes"]) == round(speech.duration_s * 25) + 10
    assert body["visemes"][0] == body["visemes"][-1] == 0 and max(body["visemes"]) > 0
    alone = client.post(f"/v1/sessions/{sid}/say", json={"audio": b64(wav)})
    assert alone.status_code == 200, alone.text
    assert alone.json()["alignment"].startswith("words+")
    client.delete(f"/v1/sessions/{sid}")


@pytest.mark.parametrize("name", ["mp3", "webm-opus", "m4a-aac"])
def test_multipart_upload(client, speech, name):
    sid = session(client)
    data = encode(speech.pcm, speech.sample_rate_hz, name)
    r = client.post(f"/v1/sessions/{sid}/say/audio", files={"audio": ("clip.bin", data)},
                    data={"transcript": SENTENCE, "style": "happy"})
    assert r.status_code == 200, r.text
    assert r.json()["transcript"] == SENTENCE and max(r.json()["visemes"]) > 0
    bad = client.post(f"/v1/sessions/{sid}/say/audio", files={"audio": ("a", data)},
                      data={"style": "{nope"})
    assert bad.status_code == 422 and bad.json()["error"]["code"] == "invalid_request"
    client.delete(f"/v1/sessions/{sid}")


def noise(seconds: float) -> bytes:
    pcm = np.random.default_rng(0).normal(0, 6000, int(16000 * seconds)).astype(np.int16)
    return encode(pcm, 16000, "wav")


@pytest.mark.parametrize("audio, status, code, words", [
    ("", 422, "invalid_request", "at least 1 character"),
    ("not base64!!", 422, "invalid_audio", "base64"),
    (b64(b"\x00" * 3000), 422, "invalid_audio", "cannot be decoded"),
    (b64(encode(np.zeros(16000, np.int16), 16000, "wav")), 422, "invalid_audio", "silent"),
    (b64(noise(1.0)), 422, "invalid_audio", "noise"),
    (b64(encode(np.zeros(16000 * 12, np.int16), 16000, "flac")), 422, "invalid_audio",
     "limit of 10 s"),
])
def test_bad_audio_is_4xx_and_the_server_stays_healthy(client, audio, status, code, words):
    sid = session(client)
    r = client.post(f"/v1/sessions/{sid}/say", json={"audio": audio})
    assert r.status_code == status, r.text
    assert r.json()["error"]["code"] == code and words in r.json()["error"]["message"]
    assert client.get(f"/v1/sessions/{sid}").status_code == 200  # the session goes on
    ok = client.post(f"/v1/sessions/{sid}/say", json={"text": "Still here."})
    assert ok.status_code == 200
    client.delete(f"/v1/sessions/{sid}")
    assert client.get("/readyz").json()["status"] == "ready"


def test_truncated_and_oversized_audio(client, speech):
    sid = session(client)
    mp3 = encode(speech.pcm, speech.sample_rate_hz, "mp3")
    r = client.post(f"/v1/sessions/{sid}/say", json={"audio": b64(mp3[:40])})
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_audio"
    big = b64(b"\x00" * 600_000)  # over max_audio_bytes, base64: the body limit refuses it
    r = client.post(f"/v1/sessions/{sid}/say", json={"audio": big})
    assert r.status_code == 413 and r.json()["error"]["code"] == "payload_too_large"
    r = client.post(f"/v1/sessions/{sid}/say/audio", files={"audio": ("a", b"\x00" * 600_000)})
    assert r.status_code == 413
    # other routes keep the small limit
    assert client.post("/v1/sessions", content=b"{" + b" " * 5000 + b"}",
                       headers={"content-type": "application/json"}).status_code == 413
    client.delete(f"/v1/sessions/{sid}")


def test_transcript_needs_audio_and_tts_needs_text(client):
    sid = session(client)
    for bad in ({"text": "hi", "transcript": "hi"}, {"audio": "AAAA", "tts": True}):
        r = client.post(f"/v1/sessions/{sid}/say", json=bad)
        assert r.status_code == 422, r.text
    client.delete(f"/v1/sessions/{sid}")


def audio_of(binaries, uid):
    return [(h, p) for h, p in binaries if h["kind"] == 2 and h["utterance_id"] == uid]


def test_stream_carries_the_users_audio_and_text_speaks_by_default(bundles, speech, wav):
    async def run():
        with live_server(bundles) as server:
            async with httpx.AsyncClient(base_url=server.url) as http:
                info = await new_session(http)
                async with connect(info) as ws:
                    url = f"/v1/sessions/{info['session_id']}/say"
                    said = (await http.post(url, json={"audio": b64(wav)})).json()
                    uid = said["utterance_id"]
                    _, got = await read_until(ws, "ended", utterance_id=uid, timeout_s=60)
                    chunks = audio_of(got, uid)
                    video = [h for h, _ in got if h["kind"] == 1 and h["utterance_id"] == uid]
                    # one chunk of rate / fps samples per frame, lead and trail included
                    assert len(chunks) == len(video) == said["frames"]
                    rate = chunks[0][0]["sample_rate_hz"]
                    assert {len(p) // 2 for _, p in chunks} == {rate // 25}
                    assert [h["pts"] for h, _ in chunks] == [h["pts"] for h in video]
                    pcm = np.concatenate([np.frombuffer(p, "<i2") for _, p in chunks])
                    lead = rate // 25 * 5
                    assert not pcm[:lead].any() and not pcm[-lead:].any()
                    body = pcm[lead:lead + len(speech.pcm)]  # the user's audio, resampled
                    assert np.abs(body.astype(np.float32)).mean() > 200
                    text = (await http.post(url, json={"text": "Hello there."})).json()
                    _, got = await read_until(ws, "ended", utterance_id=text["utterance_id"])
                    assert len(audio_of(got, text["utterance_id"])) == text["frames"]
                    quiet = (await http.post(url, json={"text": "Hi.", "tts": False})).json()
                    _, got = await read_until(ws, "ended", utterance_id=quiet["utterance_id"])
                    assert not audio_of(got, quiet["utterance_id"])

    asyncio.run(run())
