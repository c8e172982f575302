"""Styles from an example over REST: ``POST /v1/avatars/{id}/styles`` names the z_style of a
reference performance; ``say`` and ``set_style`` take the name; bad references get a 4xx."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from tests.server.conftest import make_settings
from tests.server.test_handlers import assert_error

URL = "/v1/avatars/tiny/styles"


@pytest.fixture(scope="module")
def client(bundles):
    with TestClient(create_app(make_settings(bundles, max_named_styles=2))) as c:
        yield c


def reference(frames: int, seed: int = 0) -> list[list[float]]:
    return np.round(np.random.default_rng(seed).normal(0, 1, (frames, 518)), 4).tolist()


def test_a_named_style_is_the_encoders_z_style_and_speaks(client, bundles):
    from avatar_runtime.bundle import Role, load_bundle

    ref = reference(100)
    made = client.post(URL, json={"name": "calm", "params": ref})
    assert made.status_code == 201, made.text
    body = made.json()
    assert body["name"] == "calm" and body["frames"] == 100 and len(body["z_style"]) == 128
    with load_bundle(bundles / "tiny") as b:  # the same encoder, run here
        want = b.model(Role.STYLE_ENCODER)(x=np.asarray([ref], np.float32))["z_style"][0]
    np.testing.assert_allclose(body["z_style"], want, atol=1e-5)
    summary = client.get("/v1/avatars/tiny").json()
    assert summary["named_styles"] == ["calm"] and summary["styles_from_examples"] is True
    assert client.get(URL).json()["styles"][0]["name"] == "calm"
    sid = client.post("/v1/sessions", json={"style": "calm"}).json()["session_id"]
    try:
        said = client.post(f"/v1/sessions/{sid}/say", json={
            "text": "hi", "tts": False, "style": {"preset": "calm", "intensity": 0.5}})
        assert said.status_code == 200, said.text
        assert client.post(f"/v1/sessions/{sid}/style", json={"style": "calm"}).json()["ok"]
    finally:
        client.delete(f"/v1/sessions/{sid}")
    assert client.delete(f"{URL}/calm").status_code == 204
    assert_error(client.delete(f"{URL}/calm"), 404)
    assert_error(client.post("/v1/sessions", json={"style": "calm"}), 422)  # forgotten


@pytest.mark.parametrize(("body", "says"), [
    ({"name": "short", "params": reference(20)}, "too short"),
    ({"name": "narrow", "params": [[0.0] * 517] * 80}, "518"),
    ({"name": "ragged", "params": [[0.0] * 518] * 79 + [[0.0] * 3]}, "518"),
    ({"name": "neutral", "params": reference(80)}, "presets"),
    ({"name": "bad name!", "params": reference(80)}, "name"),
    ({"name": "long", "params": [[0.0] * 518] * 1501}, "1500"),
    ({"name": "empty", "params": []}, "params"),
    ({"params": reference(80)}, "name"),
])
def test_bad_references_are_422_and_name_what_is_wrong(client, body, says):
    got = assert_error(client.post(URL, json=body), 422)
    assert says in got["message"], got
    assert body.get("name") not in [s["name"] for s in client.get(URL).json()["styles"]]


def test_nan_is_refused_and_the_cap_is_409(client):
    raw = '{"name": "nan", "params": [' + ", ".join(["[NaN" + ", 0" * 517 + "]"] * 80) + "]}"
    assert_error(client.post(URL, content=raw, headers={"Content-Type": "application/json"}),
                 422)
    for i in range(2):
        assert client.post(URL, json={"name": f"s{i}", "params": reference(70, i)}
                           ).status_code == 201
    assert client.post(URL, json={"name": "s0", "params": reference(70, 5)}).status_code == 201
    assert_error(client.post(URL, json={"name": "s2", "params": reference(70)}), 409,
                 "too_many_styles")
    assert_error(client.post("/v1/avatars/ghost/styles", json={"name": "x",
                                                               "params": reference(70)}), 404)
    for i in range(2):
        client.delete(f"{URL}/s{i}")
