"""The Kubernetes manifests (docker/k8s), checked without a cluster: they parse, their numbers
agree with the server's settings, and the session routing sends every URL a session is created
with to the replica that holds it (the router's own regex applied to the server's own URLs)."""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import urlsplit

import pytest
import yaml
from fastapi.testclient import TestClient

from server.app import create_app
from server.metrics import Metrics
from server.settings import Settings
from tests.server.conftest import make_settings

K8S = Path(__file__).resolve().parents[2] / "docker" / "k8s"


def docs(name: str) -> list[dict]:
    return [d for d in yaml.safe_load_all((K8S / name).read_text()) if d]


def by_kind(items: list[dict], kind: str) -> list[dict]:
    return [d for d in items if d["kind"] == kind]


def env_of(container: dict) -> dict[str, str]:
    return {e["name"]: e.get("value") for e in container.get("env", [])}


ALL = docs("avatar.yaml") + docs("router.yaml")
SETS = {name: by_kind(docs(name), "StatefulSet")[0] for name in ("avatar.yaml",
                                                                 "avatar-gpu.yaml")}


def test_every_manifest_parses_into_the_expected_objects():
    kinds = sorted(d["kind"] for d in ALL)
    assert kinds == sorted(["StatefulSet", "Service", "Service", "PodDisruptionBudget",
                            "HorizontalPodAutoscaler", "ConfigMap", "Deployment", "Service",
                            "Ingress"])
    assert all(d["metadata"]["namespace"] == "avatar" for d in ALL)


@pytest.mark.parametrize("name", sorted(SETS))
def test_the_replicas_probe_drain_and_run_locked_down(name):
    sts = SETS[name]
    pod = sts["spec"]["template"]["spec"]
    (c,) = pod["containers"]
    env = env_of(c)
    fields = set(Settings.model_fields)
    assert all(k[7:].lower() in fields for k in env if k.startswith("AVATAR_"))
    assert c["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert c["livenessProbe"]["httpGet"]["path"] == "/livez"
    assert c["lifecycle"]["preStop"]["exec"]["command"][-1] == "drain"
    drain, graceful = float(env["AVATAR_DRAIN_TIMEOUT_S"]), float(env["AVATAR_GRACEFUL_SHUTDOWN_S"])
    assert pod["terminationGracePeriodSeconds"] > (drain + 5) + graceful + 5
    assert pod["securityContext"]["runAsNonRoot"] and pod["securityContext"]["runAsUser"] == 10001
    assert c["securityContext"]["readOnlyRootFilesystem"] is True
    assert {"name": "tmp", "mountPath": "/tmp"} in c["volumeMounts"]
    assert c["resources"]["limits"]["cpu"] and c["resources"]["limits"]["memory"]
    assert sts["spec"]["serviceName"] == "avatar-pods"
    if "gpu" in name:
        assert c["resources"]["limits"]["nvidia.com/gpu"] == 1 == \
            c["resources"]["requests"]["nvidia.com/gpu"]
        assert c["image"].endswith(":cuda")


def test_the_prestop_command_exists():
    from avatar_runtime.cli import build_parser

    assert "drain" in build_parser().format_help()


def test_services_hpa_and_pdb_agree_with_the_server():
    services = {s["metadata"]["name"]: s for s in by_kind(ALL, "Service")}
    assert services["avatar-pods"]["spec"]["clusterIP"] == "None"
    assert services["avatar-pods"]["spec"]["publishNotReadyAddresses"] is True
    hpa = by_kind(ALL, "HorizontalPodAutoscaler")[0]["spec"]
    assert hpa["scaleTargetRef"] == {"apiVersion": "apps/v1", "kind": "StatefulSet",
                                     "name": "avatar"}
    metric = hpa["metrics"][0]["pods"]["metric"]["name"]
    assert Metrics().registry.get_sample_value(metric) is not None  # the server exports it
    assert by_kind(ALL, "PodDisruptionBudget")[0]["spec"]["maxUnavailable"] == 1


def router_regex() -> tuple[re.Pattern, str]:
    conf = by_kind(ALL, "ConfigMap")[0]["data"]["nginx.conf"]
    m = re.search(r"location ~ (\S+) \{\s*proxy_pass (\S+);", conf)
    assert m, "no per-replica location in the router"
    return re.compile(m.group(1).replace("(?<", "(?P<")), m.group(2)


@pytest.mark.parametrize("replica", ["avatar-0", "avatar-3", "avatar-17"])
def test_session_urls_reach_the_replica_that_made_them(bundles, replica):
    sts = SETS["avatar.yaml"]
    env = env_of(sts["spec"]["template"]["spec"]["containers"][0])
    public = env["AVATAR_PUBLIC_URL"].replace("$(POD_NAME)", replica)
    ingress = by_kind(ALL, "Ingress")[0]["spec"]
    assert urlsplit(public).hostname == ingress["rules"][0]["host"]
    with TestClient(create_app(make_settings(bundles, public_url=public))) as c:
        made = c.post("/v1/sessions", json={}).json()
    pattern, upstream = router_regex()
    for url in (made["stream_url"], made["session_url"] + "/say", made["session_url"]):
        path = urlsplit(url).path
        m = pattern.match(path)
        assert m, f"the router does not route {path}"
        target = upstream.replace("$pod", m["pod"]).replace("$rest", m["rest"]) \
            .replace("$is_args$args", "")
        host = urlsplit(target).hostname
        namespace = sts["metadata"]["namespace"]
        assert host == f"{replica}.{sts['spec']['serviceName']}.{namespace}.svc.cluster.local"
        assert urlsplit(target).path == "/" + path.split("/", 3)[3]  # /v1/sessions/...
    assert not pattern.match("/v1/sessions")  # new sessions go to any ready replica
