"""The hidden style labels are read by evaluation only (issue 4: "no training code may read it").

The source of every module under ``training/`` is scanned: only ``training/evaluate/`` may import
the reader or name the hidden folder; the dataset builder and the synthetic shoot (which writes
its truth apart from the capture folder) may import the *writer* and the folder name it writes
to, nothing else.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
WRITERS = (ROOT / "training" / "data" / "build.py", ROOT / "training" / "capture" / "synth.py")


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr):
            if isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
                ids.add(id(body[0].value))
    return ids


def _violations(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    docs = _docstrings(tree)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "training.evaluate.hidden":
            names = {a.name for a in node.names}
            if path not in WRITERS or not names <= {"write_hidden_styles", "HIDDEN_DIR"}:
                found.append(f"imports {sorted(names)} from training.evaluate.hidden")
        elif isinstance(node, ast.Import) and any(
            a.name.startswith("training.evaluate") for a in node.names
        ):
            found.append("imports training.evaluate")
        elif isinstance(node, ast.ImportFrom) and node.module in (
            "training.evaluate",
            "training.evaluate.synth_pictures",
        ):
            found.append(f"imports {node.module}")
        elif (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and id(node) not in docs
            and "hidden" in node.value.lower()
        ):
            found.append(f"names {node.value!r}")
        elif isinstance(node, ast.Name) and node.id in ("load_hidden_styles",):
            found.append(f"uses {node.id}")
    return found


def test_no_training_module_reads_the_hidden_labels() -> None:
    offenders = []
    for path in sorted((ROOT / "training").rglob("*.py")):
        if "evaluate" in path.relative_to(ROOT / "training").parts:
            continue
        found = _violations(path)
        if path == ROOT / "training" / "cli.py":  # `avatar synth --pictures` draws the plots
            found = [v for v in found if v != "imports training.evaluate.synth_pictures"]
        offenders += [f"{path.relative_to(ROOT)}: {v}" for v in found]
    assert not offenders, "; ".join(offenders)


def test_the_scan_catches_a_reader(tmp_path) -> None:
    bad = tmp_path / "trainer.py"
    bad.write_text(
        "from training.evaluate.hidden import load_hidden_styles\nx = 'hidden/take1.npz'\n"
    )
    assert len(_violations(bad)) == 2
