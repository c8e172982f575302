"""Server pieces without a server: settings, tickets, Origin, rate limits, the wire format."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from server.auth import RateWindow, Tickets, TokenBucket, origin_allowed, ticket_from
from server.errors import RateLimited, Unauthorized
from server.protocol import (
    HEADER,
    CloseCode,
    Interrupt,
    Say,
    StreamClose,
    pack_audio,
    pack_video,
    parse_client,
    unpack,
)
from server.settings import Settings, uvicorn_options


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_settings_from_environment_and_cross_checks(monkeypatch, tmp_path):
    monkeypatch.setenv("AVATAR_MAX_SESSIONS", "5")
    monkeypatch.setenv("AVATAR_API_KEYS", '["k1"]')
    monkeypatch.setenv("AVATAR_HOST", "0.0.0.0")
    s = Settings(bundles=tmp_path)
    assert s.max_sessions == 5 and s.key_values() == ["k1"] and "k1" not in repr(s)
    monkeypatch.delenv("AVATAR_API_KEYS")
    with pytest.raises(ValidationError, match="without API keys"):
        Settings(bundles=tmp_path)
    monkeypatch.delenv("AVATAR_HOST")
    with pytest.raises(ValidationError, match="refused with AVATAR_ENV=production"):
        Settings(bundles=tmp_path, faults=True, env="production")
    for bad in ("*", "https://app.example/", "app.example"):
        with pytest.raises(ValidationError, match="allowed origin"):
            Settings(bundles=tmp_path, allowed_origins=[bad])
    assert Settings(bundles=tmp_path, host="::1").host == "::1"  # loopback v6 is fine open


def test_list_settings_take_json_or_commas_and_never_echo_a_key(monkeypatch, tmp_path):
    monkeypatch.setenv("AVATAR_API_KEYS", " k1, k2 ,")
    monkeypatch.setenv("AVATAR_ALLOWED_ORIGINS", '["https://app.example"]')
    s = Settings(bundles=tmp_path)
    assert s.key_values() == ["k1", "k2"] and s.allowed_origins == ["https://app.example"]
    monkeypatch.setenv("AVATAR_API_KEYS", '["secret-key-1",')
    with pytest.raises(ValidationError, match="not a JSON list") as err:
        Settings(bundles=tmp_path)
    assert "secret-key-1" not in str(err.value)


def test_serve_names_the_bad_setting(monkeypatch, tmp_path, capsys):
    from avatar_runtime.cli import main

    monkeypatch.setenv("AVATAR_API_KEYS", '["secret-key-1",')
    assert main(["serve", "--bundles", str(tmp_path)]) != 0
    err = capsys.readouterr().err
    assert "bad settings: AVATAR_API_KEYS: not a JSON list" in err and "secret-key-1" not in err


def test_uvicorn_runs_with_the_production_flags(tmp_path):
    opts = uvicorn_options(Settings(bundles=tmp_path))
    assert opts["ws"] == "websockets-sansio" and opts["ws_max_size"] == 65536
    assert opts["ws_per_message_deflate"] is False and opts["server_header"] is False
    assert opts["ws_ping_interval"] == 5 and opts["ws_ping_timeout"] == 10
    assert opts["timeout_graceful_shutdown"] == 20 and opts["access_log"] is False


def test_tickets_are_single_use_short_lived_and_bound_to_a_session():
    clock = Clock()
    tickets = Tickets(ttl_s=30, clock=clock)
    t = tickets.issue("s1")
    with pytest.raises(Unauthorized, match="another session"):
        tickets.redeem(t, "s2")
    t = tickets.issue("s1")
    tickets.redeem(t, "s1")
    with pytest.raises(Unauthorized, match="unknown, used or expired"):
        tickets.redeem(t, "s1")  # replayed
    t = tickets.issue("s1")
    clock.t += 31
    with pytest.raises(Unauthorized):
        tickets.redeem(t, "s1")
    with pytest.raises(Unauthorized, match="needs a ticket"):
        tickets.redeem(None, "s1")
    t = tickets.issue("s1")
    tickets.revoke("s1")
    with pytest.raises(Unauthorized):
        tickets.redeem(t, "s1")
    assert ticket_from(["avatar.v1", "avatar.ticket.abc"], "q") == "abc"
    assert ticket_from(["avatar.v1"], "q") == "q"


@pytest.mark.parametrize(("origin", "host", "ok"), [
    (None, "127.0.0.1:8000", True),
    ("https://app.example", "avatar.internal", True),
    ("http://127.0.0.1:8000", "127.0.0.1:8000", True),  # the server's own page
    ("http://localhost:8000", "localhost:8000", True),
    ("http://127.0.0.1:9999", "127.0.0.1:8000", False),
    ("https://evil.example", "127.0.0.1:8000", False),
    ("null", "127.0.0.1:8000", False),
    ("https://app.example.evil.net", "127.0.0.1:8000", False),
    ("https://evilapp.example", "127.0.0.1:8000", False),
    ("http://app.example", "127.0.0.1:8000", False),  # scheme mismatch of an allowed origin
    ("https://127.0.0.1:8000", "127.0.0.1:8000", False),  # scheme mismatch with the socket
    ("http://evil.example:8000", "evil.example:8000", False),  # DNS rebinding, open server
])
def test_origin_allow_list(tmp_path, origin, host, ok):
    s = Settings(bundles=tmp_path, allowed_origins=["https://app.example"])
    assert origin_allowed(origin, s, host=host, secure=False) is ok


def test_same_origin_behind_api_keys(tmp_path):
    s = Settings(bundles=tmp_path, api_keys=["k"], host="0.0.0.0")
    assert origin_allowed("https://avatar.example", s, host="avatar.example", secure=True)
    assert not origin_allowed("https://other.example", s, host="avatar.example", secure=True)
    assert not origin_allowed("http://avatar.example", s, host="avatar.example", secure=True)


def test_rate_window_and_token_bucket_reset_with_time():
    clock = Clock()
    window = RateWindow(limit=10, window_s=60, clock=clock)
    for _ in range(10):
        window.hit("k")
    with pytest.raises(RateLimited) as info:
        window.hit("k")
    assert 0 < info.value.retry_after_s <= 60
    window.hit("other")
    clock.t += 61
    window.hit("k")


def test_retry_after_is_rounded_up_so_waiting_that_long_is_enough():
    from server.errors import api_error_response

    clock = Clock()
    window = RateWindow(limit=1, window_s=60, clock=clock)
    window.hit("k")
    clock.t += 0.6
    with pytest.raises(RateLimited) as info:
        window.hit("k")
    seconds = int(api_error_response(info.value).headers["Retry-After"])
    assert seconds == 60  # 59.4 s left: 59 would be refused again
    clock.t += seconds
    window.hit("k")
    bucket = TokenBucket(rate=20, burst=40, clock=clock)
    assert sum(bucket.take() for _ in range(1000)) == 40
    clock.t += 1.0
    assert sum(bucket.take() for _ in range(1000)) == 20


def test_binary_messages_round_trip():
    rgba = np.random.default_rng(0).integers(0, 256, (4, 6, 4), np.uint8)
    head, payload = unpack(pack_video(77, "abc123def456", rgba, repeated=True))
    assert head == {"kind": 1, "format": 1, "flags": 1, "pts": 77,
                    "utterance_id": "abc123def456", "width": 6, "height": 4,
                    "sample_rate_hz": 0}
    assert np.array_equal(np.frombuffer(payload, np.uint8).reshape(4, 6, 4), rgba)
    pcm = np.arange(-5, 5, dtype=np.int16)
    head, payload = unpack(pack_audio(3, "u1", pcm, 22050))
    assert head["kind"] == 2 and head["sample_rate_hz"] == 22050 and head["width"] == 0
    assert np.array_equal(np.frombuffer(payload, "<i2"), pcm)
    assert unpack(pack_video(0, None, rgba, repeated=False))[0]["utterance_id"] is None
    assert HEADER.size == 36
    with pytest.raises(ValueError):
        unpack(b"AVTR" + b"\0" * 40)


def test_client_messages_parse_or_close_1008():
    say = parse_client(json.dumps({"type": "say", "text": "Hi", "style": "happy",
                                   "request_id": "r1"}))
    assert isinstance(say, Say) and say.utterance.text == "Hi" and say.request_id == "r1"
    assert isinstance(parse_client('{"type": "interrupt"}'), Interrupt)
    assert parse_client('{"type": "say", "text": "Hi"}', tts=True).utterance.spoken
    assert parse_client('{"type": "say", "text": "Hi"}', tts=False).utterance.tts is False
    assert parse_client('{"type": "say", "text": "Hi", "tts": false}',
                        tts=True).utterance.tts is False  # its own tts wins
    for text, code in (("{oops", "malformed_json"), ("[1, 2]", "malformed_message"),
                       ('{"type": 3}', "malformed_message"), ('{"type": "dance"}',
                                                              "unknown_type"),
                       ("[" * 100_000, "malformed_json")):
        with pytest.raises(StreamClose) as info:
            parse_client(text)
        assert info.value.code == CloseCode.POLICY and info.value.error_code == code
        assert len(info.value.reason.encode()) <= 123
    for text in ('{"type": "say"}', '{"type": "say", "text": "a", "phonemes": []}',
                 '{"type": "interrupt", "extra": 1}', '{"type": "set_style", "style": "x", '
                 '"oops": 1}'):
        with pytest.raises(ValueError):
            parse_client(text)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=200) | st.binary(max_size=200).map(lambda b: b.decode("latin-1")))
def test_any_text_message_is_a_message_or_a_documented_error(text):
    try:
        parse_client(text)
    except (StreamClose, ValueError):
        pass


def test_out_queue_drops_the_oldest_video_never_audio_or_control():
    import asyncio
    from types import SimpleNamespace

    from server.metrics import Metrics
    from server.stream import Outbound, OutQueue

    metrics = Metrics()
    q = OutQueue(2, SimpleNamespace(metrics=metrics))
    q.put(Outbound('{"type": "ready"}', 0))
    for pts in range(5):
        q.put(Outbound(b"audio", pts, "u1"))
        q.put(Outbound(b"video", pts, "u1", video=True))
    assert q.dropped == 3 and len(q) == 1 + 5 + 2
    assert q.lag_frames(4) == 4
    q.put(Outbound(b"video", 5, "u2", video=True))
    q.drop_utterances({"u1"})
    assert q.dropped == 4  # one more for the u2 frame's room; the interrupt drop is not counted
    items = asyncio.run(_drain(q))
    assert [(i.pts, i.utterance_id) for i in items] == [(0, None), (5, "u2")]
    assert metrics.registry.get_sample_value("frames_dropped_total", {"where": "connection"}) == 4
    assert metrics.registry.get_sample_value("send_queue_depth") == 0


async def _drain(q):  # noqa: ANN001, ANN202
    return [await q.get() for _ in range(len(q))]
