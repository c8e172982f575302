"""The serving path (``avatar_runtime``, ``server``) never unpickles (RELIABILITY.md S-10)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
UNSAFE = {("torch", "load"), ("pickle", "load"), ("pickle", "loads"), ("joblib", "load"),
          ("dill", "load"), ("cloudpickle", "load")}


def _problems(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names]
            module = getattr(node, "module", None) or ""
            if {"pickle", "dill", "cloudpickle", "joblib"} & {module, *names}:
                out.append(f"{path.name}:{node.lineno} imports a pickle library")
        if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute):
            continue
        owner = node.func.value.id if isinstance(node.func.value, ast.Name) else ""
        call = (owner, node.func.attr)
        keywords = {k.arg: k.value for k in node.keywords}
        if call in UNSAFE:
            out.append(f"{path.name}:{node.lineno} calls {owner}.{node.func.attr}")
        if call[1] == "load" and owner in ("np", "numpy"):
            flag = keywords.get("allow_pickle")
            if isinstance(flag, ast.Constant) and flag.value is True:
                out.append(f"{path.name}:{node.lineno} np.load(allow_pickle=True)")
        if call == ("yaml", "load") and "Loader" not in keywords:
            out.append(f"{path.name}:{node.lineno} yaml.load without a safe Loader")
    return out


def test_no_pickle_in_the_serving_path():
    files = [p for pkg in ("avatar_runtime", "server") for p in (ROOT / pkg).rglob("*.py")]
    assert len(files) > 30
    problems = [msg for p in files for msg in _problems(p)]
    assert not problems, problems


def test_the_checker_sees_what_it_forbids(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy as np\nimport torch\nnp.load('x', allow_pickle=True)\n"
                   "torch.load('m.pt')\nimport pickle\n")
    assert len(_problems(bad)) == 3
