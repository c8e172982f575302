"""The REST handlers through ``TestClient``: shapes, errors, admission, auth, render, drain."""

from __future__ import annotations

import io

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from tests.server.conftest import make_settings

KEY_A, KEY_B = "key-alpha-123456", "key-bravo-654321"


@pytest.fixture(scope="module")
def client(bundles):
    settings = make_settings(bundles, max_sessions=3, max_sessions_per_key=3,
                             sessions_per_minute_per_key=1000, max_body_bytes=4096,
                             allowed_origins=["https://app.example"])
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture(scope="module")
def keyed(bundles):
    settings = make_settings(bundles, api_keys=[KEY_A, KEY_B], max_sessions=3,
                             max_sessions_per_key=2)
    with TestClient(create_app(settings)) as c:
        yield c


def auth(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def assert_error(response, status: int, code: str | None = None) -> dict:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error"} and isinstance(body["error"]["message"], str)
    if code is not None:
        assert body["error"]["code"] == code
    return body["error"]


def test_health(client):
    assert client.get("/livez").json() == {"status": "ok"}
    ready = client.get("/readyz?verbose=true").json()
    assert ready["status"] == "ready" and ready["avatars"] == ["tiny"]
    assert ready["avatar_states"] == {"tiny": "ready"} and ready["max_sessions"] == 3
    metrics = client.get("/metrics").text
    for name in ("active_sessions", "sessions_total", "frames_sent_total", "frames_dropped_total",
                 "ttff_seconds", "stage_seconds", "ws_close_total", "session_free_seconds"):
        assert name in metrics


def test_framework_errors_have_the_one_shape(client):
    assert_error(client.get("/nope"), 404, "not_found")
    assert_error(client.delete("/livez"), 405, "method_not_allowed")
    err = assert_error(client.post("/v1/sessions", json={"format": "h264"}), 422,
                       "invalid_request")
    assert "format" in err["message"] and "\n" not in err["message"]
    assert_error(client.post("/v1/sessions", content=b"{not json",
                             headers={"content-type": "application/json"}), 422)


def test_body_limit_is_json_413_with_and_without_content_length(client):
    big = b'{"avatar": "' + b"a" * 5000 + b'"}'
    assert_error(client.post("/v1/sessions", content=big,
                             headers={"content-type": "application/json"}), 413,
                 "payload_too_large")

    def chunks(n):
        for _ in range(n):
            yield b"a" * 1000

    assert_error(client.post("/v1/sessions", content=chunks(10),
                             headers={"content-type": "application/json"}), 413,
                 "payload_too_large")
    # the routes that take audio allow its limit (base64) on top
    limit = client.app.state.server.settings.max_audio_bytes * 4 // 3 + 4096
    assert_error(client.post("/v1/render", content=chunks(limit // 1000 + 1),
                             headers={"content-type": "application/json"}), 413)
    assert client.post("/v1/render", content=b"a" * 5000,
                       headers={"content-type": "application/json"}).status_code == 422
    assert client.get("/livez").status_code == 200


def test_avatars(client):
    listing = client.get("/v1/avatars").json()
    assert listing["default"] == "tiny"
    (tiny,) = listing["avatars"]
    assert tiny["width"] == tiny["height"] == 128 and tiny["fps"] == 25
    detail = client.get("/v1/avatars/tiny").json()
    assert tiny == detail  # the list holds every field docs/server.md names
    assert {"dims", "styles", "style_map", "formats", "tier", "default_style"} <= set(tiny)
    assert {s["name"] for s in detail["styles"]} == {"happy", "neutral", "sad"}
    assert all(len(s["point"]) == 2 for s in detail["styles"])
    assert detail["dims"]["style"] == 128
    png = client.get(detail["style_map"]["url"])
    assert png.headers["content-type"] == "image/png" and png.content[:4] == b"\x89PNG"
    assert_error(client.get("/v1/avatars/ghost"), 404, "not_found")
    assert_error(client.get("/v1/avatars/ghost/style-map.png"), 404)


def test_session_say_interrupt_delete(client):
    created = client.post("/v1/sessions", json={"style": "happy"})
    assert created.status_code == 201, created.text
    s = created.json()
    assert s["stream_url"].startswith("ws://") and s["stream_url"].endswith("/stream")
    assert s["width"] == 128 and len(s["ticket"]) >= 32
    sid = s["session_id"]
    said = client.post(f"/v1/sessions/{sid}/say", json={"text": "Hello there.", "style": "sad"})
    assert said.status_code == 200, said.text
    body = said.json()
    assert body["frames"] == round(body["duration_s"] * 25) == len(body["visemes"])
    assert max(body["visemes"]) > 0
    timed = client.post(f"/v1/sessions/{sid}/say", json={"visemes": [
        {"viseme": "aa", "start_s": 0.0, "end_s": 0.4}]}).json()
    assert timed["frames"] == 20  # 0.2 lead + 0.4 + 0.2 trail
    assert client.get(f"/v1/sessions/{sid}").json()["connected"] is False
    stopped = client.post(f"/v1/sessions/{sid}/interrupt", json={}).json()["interrupted"]
    assert set(stopped) == {body["utterance_id"], timed["utterance_id"]}
    assert client.post(f"/v1/sessions/{sid}/style", json={"style": [0.1, 0.1]}).json()["ok"]
    assert client.post(f"/v1/sessions/{sid}/style",
                       json={"style": {"point": [0.1, 0.1], "intensity": 0.5}}).json()["ok"]
    assert client.delete(f"/v1/sessions/{sid}").status_code == 204
    assert_error(client.get(f"/v1/sessions/{sid}"), 404)
    assert_error(client.delete(f"/v1/sessions/{sid}"), 404)


@pytest.mark.parametrize("bad", [
    {"text": ""},
    {"text": "hi", "style": "nobody"},
    {"text": "hi", "style": {"preset": "neutral", "intensity": 1.51}},
    {"text": "hi", "style": {"keyframes": [{"t_s": 0, "preset": "neutral"}], "intensity": 1}},
    {"text": "hi", "phonemes": []},
    {"visemes": [{"viseme": "aa", "start_s": 0.0, "end_s": 1e9}]},
    {"visemes": [{"viseme": "aa", "start_s": 0.5, "end_s": 0.1}]},
    {"text": "x" * 20_001},
    {"text": "\ufdfa" * 200},  # NFKC grows it 18-fold past the limit
    {"text": "hi", "rate": 9},
])
def test_bad_utterances_are_422(client, bad):
    sid = client.post("/v1/sessions", json={}).json()["session_id"]
    try:
        assert_error(client.post(f"/v1/sessions/{sid}/say", json=bad), 422)
    finally:
        client.delete(f"/v1/sessions/{sid}")


def test_admission_at_capacity_is_503_with_retry_after(client):
    ids = [client.post("/v1/sessions", json={}).json()["session_id"] for _ in range(3)]
    try:
        refused = client.post("/v1/sessions", json={})
        assert_error(refused, 503, "at_capacity")
        assert int(refused.headers["Retry-After"]) >= 1
        assert_error(client.get("/readyz"), 503, "at_capacity")
    finally:
        for sid in ids:
            client.delete(f"/v1/sessions/{sid}")
    assert client.get("/readyz").status_code == 200
    assert_error(client.post("/v1/sessions", json={"avatar": "ghost"}), 404)
    assert_error(client.post("/v1/sessions", json={"style": "nobody"}), 422)


def test_api_keys_and_per_key_limits(keyed):
    assert_error(keyed.get("/v1/avatars"), 401, "unauthorized")
    assert_error(keyed.get("/v1/avatars", headers=auth("wrong")), 401)
    assert_error(keyed.get("/v1/avatars", headers={"Authorization": KEY_A}), 401)
    assert keyed.get("/v1/avatars", headers=auth(KEY_A)).status_code == 200
    assert keyed.get("/livez").status_code == 200  # probes need no key
    a = [keyed.post("/v1/sessions", json={}, headers=auth(KEY_A)) for _ in range(2)]
    assert all(r.status_code == 201 for r in a)
    third = keyed.post("/v1/sessions", json={}, headers=auth(KEY_A))
    assert_error(third, 429, "rate_limited")
    assert "Retry-After" in third.headers
    b = keyed.post("/v1/sessions", json={}, headers=auth(KEY_B))
    assert b.status_code == 201
    sid = a[0].json()["session_id"]
    assert_error(keyed.get(f"/v1/sessions/{sid}", headers=auth(KEY_B)), 404)  # not B's
    assert_error(keyed.post(f"/v1/sessions/{sid}/say", json={"text": "hi"}), 401)
    for r, key in ((a[0], KEY_A), (a[1], KEY_A), (b, KEY_B)):
        assert keyed.delete(f"/v1/sessions/{r.json()['session_id']}",
                            headers=auth(key)).status_code == 204


def test_render_webm_with_alpha_and_mp4(client):
    from avatar_runtime.media import read_video

    r = client.post("/v1/render", json={"text": "Hi there.", "style": "happy"})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "video/webm"
    frames = int(r.headers["X-Frames"])
    path = io.BytesIO(r.content)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "out.webm"
        f.write_bytes(path.getvalue())
        clip = read_video(f)
        assert len(clip.frames) == frames > 10
        alpha = clip.frames[..., 3]
        assert alpha.min() < 20 and alpha.max() > 235  # a matte, not a flat plane
        mp4 = client.post("/v1/render", json={"text": "Hi.", "format": "mp4",
                                               "background": "#204060"})
        assert mp4.status_code == 200 and mp4.headers["content-type"] == "video/mp4"
        g = Path(tmp) / "out.mp4"
        g.write_bytes(mp4.content)
        corner = read_video(g).frames[0, 0, 0, :3].astype(int)
        assert np.abs(corner - [0x20, 0x40, 0x60]).max() < 12
    assert_error(client.post("/v1/render", json={"text": "Hi.", "format": "mp4",
                                                 "codec": "vp8"}), 422)


def test_drain_flips_readiness_and_refuses_sessions(bundles):
    with TestClient(create_app(make_settings(bundles, drain_timeout_s=0.5))) as c:
        sid = c.post("/v1/sessions", json={}).json()["session_id"]
        assert c.post("/admin/drain").status_code == 202
        assert_error(c.get("/readyz"), 503, "draining")
        assert_error(c.post("/v1/sessions", json={}), 503, "draining")
        assert c.get("/livez").status_code == 200
        for _ in range(50):
            if not c.app.state.server.manager.sessions:
                break
            import time

            time.sleep(0.05)
        assert_error(c.get(f"/v1/sessions/{sid}"), 404)


def test_openapi_lists_every_route(client):
    paths = client.get("/openapi.json").json()["paths"]
    for path in ("/livez", "/readyz", "/metrics", "/v1/avatars", "/v1/avatars/{avatar_id}",
                 "/v1/avatars/{avatar_id}/style-map.png", "/v1/sessions",
                 "/v1/sessions/{session_id}/say", "/v1/sessions/{session_id}/interrupt",
                 "/v1/sessions/{session_id}", "/v1/render", "/admin/drain"):
        assert path in paths
    assert "ErrorResponse" in client.get("/openapi.json").json()["components"]["schemas"]


def test_cors_allows_only_the_listed_origins_without_credentials(client):
    def preflight(origin: str):
        return client.options("/v1/sessions", headers={
            "Origin": origin, "Access-Control-Request-Method": "POST",
            "Access-Control-Request-Headers": "authorization,content-type"})

    ok = preflight("https://app.example")
    assert ok.headers["access-control-allow-origin"] == "https://app.example"
    assert "access-control-allow-credentials" not in ok.headers
    for origin in ("https://evil.example", "https://app.example.evil.net", "null"):
        assert "access-control-allow-origin" not in preflight(origin).headers
    plain = client.get("/v1/avatars", headers={"Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in plain.headers


def test_session_creations_per_minute_are_limited_per_key(bundles):
    settings = make_settings(bundles, api_keys=[KEY_A, KEY_B], sessions_per_minute_per_key=2)
    with TestClient(create_app(settings)) as c:
        for _ in range(2):
            sid = c.post("/v1/sessions", json={}, headers=auth(KEY_A)).json()["session_id"]
            assert c.delete(f"/v1/sessions/{sid}", headers=auth(KEY_A)).status_code == 204
        third = c.post("/v1/sessions", json={}, headers=auth(KEY_A))
        err = assert_error(third, 429, "rate_limited")
        assert "in 60 s" in err["message"] and 0 < int(third.headers["Retry-After"]) <= 60
        other = c.post("/v1/sessions", json={}, headers=auth(KEY_B))  # keys are apart
        assert other.status_code == 201


def test_a_public_url_addresses_the_replica_that_holds_the_session(bundles):
    settings = make_settings(bundles, public_url="https://avatars.example/pods/avatar-2")
    with TestClient(create_app(settings)) as c:
        s = c.post("/v1/sessions", json={}).json()
        assert s["stream_url"] == \
            f"wss://avatars.example/pods/avatar-2/v1/sessions/{s['session_id']}/stream"
        assert s["session_url"] == \
            f"https://avatars.example/pods/avatar-2/v1/sessions/{s['session_id']}"
    with TestClient(create_app(make_settings(bundles))) as c:
        s = c.post("/v1/sessions", json={}).json()
        assert s["session_url"] == f"http://testserver/v1/sessions/{s['session_id']}"
    import pydantic

    with pytest.raises(pydantic.ValidationError, match="public_url"):
        make_settings(bundles, public_url="avatars.example/")
