"""``make audit``: known vulnerabilities in the pinned runtime set, and high-severity code findings.

    .venv/bin/python scripts/audit.py

1. bandit over the shipped code (``avatar_runtime``, ``server``, ``clients``) at medium severity
   and up: any finding fails (the low ones, asserts and the motion's ``random``, are listed in
   docs/reliability.md).
2. pip-audit over the runtime set as this environment resolved it (``runtime_requirements.py
   --pinned``), with ``--strict``: a package it cannot look up fails too. The ignores are in
   ``AUDIT_IGNORES`` below, each with its date and reason.

pip-audit needs a vulnerability service: PyPI's JSON API (``https://pypi.org/pypi/<name>/<v>/
json``) or OSV (``https://api.osv.dev``). A machine that reaches only the package index (as the
development machines here) cannot run pip-audit; this script says so and exits 2 instead of
reporting every package as "not found on PyPI". It then audits what it can from PyPI's
per-project JSON, which lists the known vulnerabilities of each project's latest release: every
pin that is its project's latest release is audited, and the others are named as not audited.
"""

from __future__ import annotations

import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
AUDIT_IGNORES: dict[str, str] = {}
"""Vulnerability id -> "YYYY-MM-DD: why it does not apply". None so far."""
# the per-version endpoint is the one pip-audit reads (this mirror serves the per-project one only)
SERVICES = {"pypi": "https://pypi.org/pypi/six/1.16.0/json",
            "osv": "https://api.osv.dev/v1/vulns/x"}


def reachable(url: str) -> bool:
    try:
        urllib.request.urlopen(url, timeout=10)  # nosec B310
        return True
    except urllib.error.HTTPError as err:
        return err.code < 500 and "osv" in url  # OSV answers 404 for an unknown id: it is up
    except OSError:
        return False


def latest_only(pins: list[str]) -> None:
    """What can be known without the service: PyPI's per-project JSON lists the known
    vulnerabilities of a project's latest release, so each pin that *is* the latest is audited
    from it; the others are named as not audited."""
    import json

    found, audited, older = [], [], []
    for pin in pins:
        name, version = pin.split("==")
        try:
            with urllib.request.urlopen(f"https://pypi.org/pypi/{name}/json",  # nosec B310
                                        timeout=20) as r:
                doc = json.load(r)
        except OSError:
            older.append(f"{pin} (no answer)")
            continue
        if doc["info"]["version"] != version:
            older.append(f"{pin} (latest {doc['info']['version']})")
            continue
        audited.append(pin)
        found += [f"{pin}: {v.get('id')} {v.get('aliases')}" for v in doc.get("vulnerabilities")
                  or [] if v.get("id") not in AUDIT_IGNORES]
    print(f"from PyPI's per-project JSON: {len(audited)} of {len(pins)} pins are their "
          f"project's latest release; known vulnerabilities in them: {len(found)}")
    for line in found:
        print(f"  {line}")
    if older:
        print(f"not audited ({len(older)}): {', '.join(older)}")


def main() -> int:
    bandit = subprocess.run([str(BIN / "bandit"), "-q", "-r", "avatar_runtime", "server",
                             "clients", "-ll"], cwd=ROOT)
    print(f"bandit (medium and high): {'none' if bandit.returncode == 0 else 'FINDINGS'}")
    service = next((name for name, url in SERVICES.items() if reachable(url)), None)
    pinned = subprocess.run([sys.executable, str(ROOT / "scripts" / "runtime_requirements.py"),
                             str(ROOT / "pyproject.toml"), "--pinned"], check=True,
                            capture_output=True, text=True).stdout
    if service is None:
        print("pip-audit: cannot audit here: neither PyPI's per-version JSON API nor OSV is "
              "reachable. Run `make audit` where one of them is: "
              f"{', '.join(SERVICES.values())}", file=sys.stderr)
        latest_only(pinned.split())
        return 2
    req = ROOT / "runs" / "runtime-pinned.txt"
    req.parent.mkdir(exist_ok=True)
    req.write_text(pinned)
    ignores = [a for vid in AUDIT_IGNORES for a in ("--ignore-vuln", vid)]
    audit = subprocess.run([str(BIN / "pip-audit"), "--strict", "--no-deps", "--disable-pip",
                            "--vulnerability-service", service, "--requirement", str(req),
                            *ignores], cwd=ROOT)
    return bandit.returncode or audit.returncode


if __name__ == "__main__":
    sys.exit(main())
