"""Admission follows the calibration: ``max_sessions=auto`` admits what the (faked) calibration
measured, ``/readyz`` and ``/metrics`` name the tier; a forced tier is the one rendered."""

from __future__ import annotations

import logging

import pytest
from fastapi.testclient import TestClient

import server.avatars
from avatar_runtime.session.capacity import Capacity, TierCost
from server.app import create_app
from tests.server.conftest import make_settings
from tests.server.test_handlers import assert_error

pytestmark = pytest.mark.gl


def fake_calibration(max_sessions: int):
    def calibrate(engine, *, seconds, duty, tiers=None):  # noqa: ANN001, ANN202
        engine.tier = "light"
        costs = (TierCost("full", 20.0, 80.0, 10), TierCost("light", 40.0, 30.0, 20))
        return Capacity("light", True, 1, max_sessions, duty, 0.02, costs, cpu="Fake CPU")
    return calibrate


def test_auto_admits_what_the_calibration_measured(bundles, monkeypatch) -> None:
    monkeypatch.setattr(server.avatars, "calibrate", fake_calibration(2))
    settings = make_settings(bundles, max_sessions_per_key=5, sessions_per_minute_per_key=100)
    assert settings.max_sessions == "auto"
    with TestClient(create_app(settings)) as client:
        ready = client.get("/readyz").json()
        assert ready["max_sessions"] == 2
        cap = ready["capacity"]["tiny"]
        assert cap["tier"] == "light" and cap["realtime_streams"] == 1 and cap["cpu"] == "Fake CPU"
        assert set(cap["tiers"]) == {"full", "light"} and 0.0 <= cap["headroom"] <= 1.0
        metrics = client.get("/metrics").text
        assert 'quality_tier{avatar="tiny",tier="light"} 1.0' in metrics
        assert 'quality_tier{avatar="tiny",tier="full"} 0.0' in metrics
        assert "capacity_sessions 2.0" in metrics and "render_headroom" in metrics
        assert client.get("/v1/avatars/tiny").json()["tier"] == "light"
        made = [client.post("/v1/sessions", json={}) for _ in range(2)]
        assert all(r.status_code == 201 for r in made)
        assert_error(client.post("/v1/sessions", json={}), 503, "at_capacity")


def test_a_set_limit_wins_and_a_limit_beyond_capacity_is_logged(bundles, monkeypatch,
                                                                   caplog) -> None:
    monkeypatch.setattr(server.avatars, "calibrate", fake_calibration(2))
    with caplog.at_level(logging.WARNING, logger="server"), \
            TestClient(create_app(make_settings(bundles, max_sessions=5))) as client:
        assert client.get("/readyz").json()["max_sessions"] == 5
    assert any("exceeds the 2 sessions" in r.getMessage() for r in caplog.records)


def test_a_forced_tier_is_measured_alone_and_rendered(bundles) -> None:
    with TestClient(create_app(make_settings(bundles, tier="light"))) as client:
        cap = client.get("/readyz").json()["capacity"]["tiny"]
        assert cap["tier"] == "light" and set(cap["tiers"]) == {"light"}
