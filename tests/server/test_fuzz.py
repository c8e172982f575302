"""OpenAPI fuzzing with schemathesis against a real server (RELIABILITY.md F-01, tier T1).

Every operation of the OpenAPI document gets positive cases (valid by the schema) and negative
ones (invalid by it), seeded: over 1000 cases in all. Oracle: no response is a 5xx; every 4xx
has the one JSON error shape; every negative case is answered 4xx; every response conforms to
the document (schemathesis' own checks: status codes, content types, response schemas, and
that a request without the API key is refused). Cases carry the server's one API key.
Left out: schemathesis' ``positive_data_acceptance``, because JSON Schema cannot say "exactly
one of text, phonemes, ..." the way the ``Utterance`` and ``Style`` validators do, so some
schema-valid bodies get a deliberate 422.
``/admin/drain`` is left out: a valid call drains the server, which ends the run.
"""

from __future__ import annotations

import collections
import os

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis.core.failures import FailureGroup
from schemathesis.generation import GenerationMode

from tests.server.conftest import live_server

EXAMPLES = int(os.environ.get("AVATAR_FUZZ_EXAMPLES", "60"))
"""Examples per operation and mode: 60 in make test (over 1000 cases); the long tier
(docs/reliability.md) sets AVATAR_FUZZ_EXAMPLES=500 for over 10 000."""
KEY = "fuzz-key-0123456789"
AUTH = {"Authorization": f"Bearer {KEY}"}
SKIP = {("POST", "/admin/drain")}


@pytest.mark.slow
def test_openapi_fuzz(bundles):
    with live_server(bundles, api_keys=[KEY], max_sessions=4, max_sessions_per_key=4,
                     sessions_per_minute_per_key=100_000, ticket_ttl_s=1.0,
                     max_utterance_s=2.0, max_text_chars=200) as server:
        schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json")
        counts: collections.Counter[str] = collections.Counter()
        problems: list[str] = []
        for result in schema.get_all_operations():
            op = result.ok()
            if (op.method.upper(), op.path) in SKIP:
                continue
            for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
                _fuzz(op, mode, server.url, counts, problems)
        tracebacks = server.logs.tracebacks()
        if tracebacks:
            print(server.logs.text()[-6000:])
        assert tracebacks == []
    total = sum(v for k, v in counts.items() if k.startswith("cases"))
    assert not problems, "\n".join(problems[:20])
    assert total >= (1000 if EXAMPLES <= 60 else 10_000), counts  # T1, or T2 (long)
    assert counts["status_5xx"] == 0
    print(dict(counts))


def _fuzz(op, mode, base_url, counts, problems) -> None:  # noqa: ANN001
    label = f"{op.method.upper()} {op.path} [{mode.value}]"

    @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck), phases=[Phase.generate])
    @given(case=op.as_strategy(generation_mode=mode))
    def run(case) -> None:  # noqa: ANN001
        headers_negative = _negative_in(case, "header")
        auth = None if headers_negative else AUTH
        response = case.call(base_url=base_url, timeout=10, headers=auth)
        status = response.status_code
        if status == 201 and op.path == "/v1/sessions":  # keep the capacity free
            httpx.delete(f"{base_url}/v1/sessions/{response.json()['session_id']}",
                         headers=AUTH)
        counts[f"cases_{mode.value}"] += 1
        counts[f"status_{status // 100}xx"] += 1
        if status >= 500:
            problems.append(f"{label}: {status} {response.text[:200]}")
            return
        if status >= 400:
            body = _json(response)
            if not (isinstance(body, dict) and set(body) == {"error"}
                    and isinstance(body["error"].get("code"), str)
                    and isinstance(body["error"].get("message"), str)):
                problems.append(f"{label}: {status} without the error shape: "
                                f"{response.text[:200]}")
        elif mode is GenerationMode.NEGATIVE and case.meta and _is_negative(case):
            problems.append(f"{label}: a negative case got {status}: query={case.query} "
                            f"body={getattr(case, 'body', None)!r:.80}")
        try:
            case.validate_response(response, headers=auth,
                                   excluded_checks=[schemathesis.checks.positive_data_acceptance])
        except (AssertionError, FailureGroup) as exc:  # schemathesis' checks fail this way
            problems.append(f"{label}: {' '.join(str(exc).split())[:300]}")

    try:
        run()
    except Unsatisfiable:  # nothing to make invalid (an operation without inputs)
        counts["unsatisfiable"] += 1


def _json(response):  # noqa: ANN001, ANN202
    try:
        return response.json()
    except ValueError:
        return None


def _negative_in(case, location: str) -> bool:  # noqa: ANN001
    components = getattr(case.meta, "components", {}) or {}
    return any(getattr(k, "value", k) == location and c.mode is GenerationMode.NEGATIVE
               for k, c in components.items())


def _is_negative(case) -> bool:  # noqa: ANN001
    """Whether schemathesis made this case invalid (some negative strategies can fall back to
    valid data when a part cannot be made invalid)."""
    components = getattr(case.meta, "components", {}) or {}
    data = getattr(getattr(case.meta, "phase", None), "data", None)
    mutations = getattr(data, "mutations", ()) or ()
    if mutations and all(m.keywords == ("additionalProperties",)
                         and m.parameter_location.value == "query" for m in mutations):
        return False  # unknown query parameters are ignored, as HTTP APIs do
    return any(getattr(c, "mode", None) is GenerationMode.NEGATIVE for c in components.values())
