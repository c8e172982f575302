"""Print the runtime dependencies of pyproject.toml, one per line (the images' pip layer).

    python scripts/runtime_requirements.py pyproject.toml [--gpu] > requirements.txt
    python scripts/runtime_requirements.py pyproject.toml --pinned   # for pip-audit

No extras: the server image has no torch. ``--gpu`` swaps onnxruntime for onnxruntime-gpu (the
CUDA image). Reading pyproject keeps the images and ``make install`` on one list. ``--pinned``
prints the runtime set as this environment resolved it instead: every runtime dependency and
everything it pulls in, transitively, as ``name==version`` (``make audit`` audits that set).
"""

from __future__ import annotations

import re
import sys
import tomllib


def requirements(pyproject: str, *, gpu: bool = False) -> list[str]:
    with open(pyproject, "rb") as f:
        deps = tomllib.load(f)["project"]["dependencies"]
    if gpu:
        deps = [re.sub(r"^onnxruntime\b", "onnxruntime-gpu", d) for d in deps]
    return deps


def pinned(deps: list[str]) -> list[str]:
    """``deps`` and their dependencies as installed here (``name==version``), sorted."""
    from importlib import metadata

    from packaging.requirements import Requirement

    seen: dict[str, str] = {}
    todo = [(Requirement(d), set()) for d in deps]
    while todo:
        req, parent_extras = todo.pop()
        env = [{"extra": e} for e in sorted(parent_extras)] or [{"extra": ""}]
        if req.marker is not None and not any(req.marker.evaluate(e) for e in env):
            continue
        name = req.name.lower().replace("_", "-")
        extras = set(req.extras)
        if name in seen and not extras:
            continue
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            raise SystemExit(f"{req.name} is not installed: run make install first") from None
        seen[name] = dist.version
        todo += [(Requirement(r), extras) for r in dist.requires or []]
    return sorted(f"{n}=={v}" for n, v in seen.items())


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    deps = requirements(args[0] if args else "pyproject.toml", gpu="--gpu" in sys.argv)
    print("\n".join(pinned(deps) if "--pinned" in sys.argv else deps))
