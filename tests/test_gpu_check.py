"""The prepared GPU check (``scripts/gpu_check.sh``) in its ``--device cpu --quick`` mode: it
runs end to end without a GPU, writes every section to the JSON, and says that the onnxruntime
CUDA path is unmeasured. Figures are not checked (DESIGN.md section 7: tests check behaviour).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_quick_cpu_run_writes_every_section(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    out = tmp_path / "gpu_check.json"
    # The tiny renderer and bf16 beside fp32 keep the run short and still take the autocast path.
    cmd = ["bash", str(ROOT / "scripts" / "gpu_check.sh"), "--device", "cpu", "--quick",
           "--renderer-preset", "tiny", "--precisions", "fp32,bf16", "--json", str(out)]
    env = dict(os.environ, PYTHON=sys.executable)
    env.pop("OUT", None)
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=150)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]

    report = json.loads(out.read_text())
    for key in ("settings", "machine", "wheels", "renderer", "decoders", "raster", "transfer",
                "streams", "ort_cuda_ep", "wall_s"):
        assert key in report, key
    assert report["ort_cuda_ep"]["measured"] is False
    assert "unmeasured" in report["ort_cuda_ep"]["reason"]
    assert report["machine"]["status"] == "ok" and report["machine"]["cpu"]

    for section in ("renderer", "decoders"):
        sec = report[section]
        assert sec["status"] == "ok", sec
        done_configs = {(r["precision"], r["batch"]) for r in sec["results"] if "ms_frame" in r}
        assert done_configs == {(p, b) for p in ("fp32", "bf16") for b in (1, 2)}
    assert report["renderer"]["preset"] == "tiny" and report["renderer"]["size"] == 256
    # The raster needs EGL; where it is missing the section says why instead of failing the run.
    raster = report["raster"]
    assert raster["status"] in ("ok", "not measured", "error"), raster
    if raster["status"] == "ok":
        assert raster["gl_renderer"] and raster["on_gpu"] is ("nvidia" in raster["gl_renderer"]
                                                              .lower())
    else:
        assert raster["error"]
    assert report["transfer"]["status"] == "skipped"

    rows = {(r["path"], r["precision"]): r for r in report["streams"]["rows"]}
    assert rows[("renderer", "fp32")]["streams"] is not None
    assert rows[("renderer", "fp32")]["batch"] == 2  # the batched configuration
    assert "| section |" in done.stdout and "unmeasured" in done.stdout
