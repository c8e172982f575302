"""A hypothesis state machine over the session REST API (RELIABILITY.md F-05, T1 size).

Random sequences of create / say / interrupt / style / delete / look-up / expire against one
app; after every step the invariants hold: the gauge equals the sessions held, never more than
the cap; every session created is either held or counted once in ``sessions_total``; a deleted
or expired session answers 404 and is never served again.
"""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import Bundle, RuleBasedStateMachine, invariant, rule

from server.app import create_app
from tests.server.conftest import make_settings

CAP = 3


@pytest.fixture(scope="module")
def client(bundles):
    app = create_app(make_settings(bundles, max_sessions=CAP, max_sessions_per_key=CAP,
                                   sessions_per_minute_per_key=100_000, ticket_ttl_s=600))
    with TestClient(app) as c:
        yield c


def test_session_state_machine(client):
    state = client.app.state.server

    class Sessions(RuleBasedStateMachine):
        ids = Bundle("ids")

        def __init__(self) -> None:
            super().__init__()
            self.live: set[str] = set()
            self.gone: set[str] = set()
            for sid in list(state.manager.sessions):  # a fresh start for every run
                client.delete(f"/v1/sessions/{sid}")
            self.ended0 = self._ended()
            self.created = 0

        def _ended(self) -> float:
            r = state.metrics.registry
            return sum(r.get_sample_value("sessions_total", {"outcome": o}) or 0
                       for o in ("deleted", "expired", "closed", "disconnected"))

        @rule(target=ids, style=st.sampled_from([None, "happy", [0.1, 0.1]]))
        def create(self, style):
            r = client.post("/v1/sessions", json={} if style is None else {"style": style})
            if len(self.live) >= CAP:
                assert r.status_code == 503 and r.json()["error"]["code"] == "at_capacity"
                return "missing"
            assert r.status_code == 201, r.text
            sid = r.json()["session_id"]
            self.live.add(sid)
            self.created += 1
            return sid

        @rule(sid=ids, text=st.sampled_from(["Hi.", "", "Good morning, team."]))
        def say(self, sid, text):
            r = client.post(f"/v1/sessions/{sid}/say", json={"text": text})
            if not text:  # the body is validated before the session is looked up
                assert r.status_code == 422
            elif sid not in self.live:
                assert r.status_code == 404
            else:
                assert r.status_code == 200 and r.json()["frames"] > 0

        @rule(sid=ids)
        def interrupt(self, sid):
            r = client.post(f"/v1/sessions/{sid}/interrupt", json={})
            assert r.status_code == (200 if sid in self.live else 404)

        @rule(sid=ids)
        def delete(self, sid):
            r = client.delete(f"/v1/sessions/{sid}")
            assert r.status_code == (204 if sid in self.live else 404)
            if sid in self.live:
                self.live.discard(sid)
                self.gone.add(sid)

        @rule(sid=ids)
        def expire(self, sid):
            """The ticket lapses with no stream: the sweeper frees it."""
            session = state.manager.sessions.get(sid)
            if session is None:
                return
            session.connect_by = 0.0
            deadline = time.monotonic() + 5
            while sid in state.manager.sessions:
                assert time.monotonic() < deadline, "an expired session was not freed"
                time.sleep(0.02)
            self.live.discard(sid)
            self.gone.add(sid)

        @rule(sid=ids)
        def look_up(self, sid):
            r = client.get(f"/v1/sessions/{sid}")
            assert r.status_code == (200 if sid in self.live else 404)

        @invariant()
        def balanced(self):
            held = set(state.manager.sessions)
            assert held == self.live and len(held) <= CAP
            gauge = state.metrics.registry.get_sample_value("active_sessions")
            assert gauge == len(held)
            assert self.created == len(self.live) + (self._ended() - self.ended0)

    run = Sessions.TestCase
    run.settings = settings(max_examples=40, stateful_step_count=15, deadline=None,
                            suppress_health_check=list(HealthCheck), derandomize=True,
                            database=None)
    run().runTest()
