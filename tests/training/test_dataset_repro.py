"""What docs/dataset.md promises about reproducibility: on one machine the same seed gives
byte-identical files, in another process and with other thread counts, and the data hash does not
depend on the commit that built the data (it covered the producer's git commit before
2026-12-18). Across CPUs it is not promised: scripts/repro_dataset.py shows which files follow
the CPU's float kernels."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

from training.data.dataset import CaptureDataset

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))

import repro_dataset  # noqa: E402


def test_the_data_hash_leaves_out_the_producer_and_covers_every_file(synth_tiny, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(synth_tiny, copy)
    original = CaptureDataset(copy).content_hash
    manifest = json.loads((copy / "dataset.json").read_text())
    manifest["producer"]["git_commit"] = "0" * 40
    (copy / "dataset.json").write_text(json.dumps(manifest, indent=2))
    assert CaptureDataset(copy).content_hash == original  # built at another commit: the same
    rel = next(iter(manifest["files"]))
    manifest["files"][rel]["sha256"] = "f" * 64
    (copy / "dataset.json").write_text(json.dumps(manifest))
    assert CaptureDataset(copy).content_hash != original  # one file differs: another hash


@pytest.mark.slow
def test_a_rebuild_in_another_process_with_other_thread_counts_is_byte_identical(synth_tiny,
                                                                                tmp_path):
    got = repro_dataset.build("tiny", tmp_path / "again", repro_dataset.VARIANTS["one-thread"])
    want = {rel: e["sha256"] for rel, e in
            json.loads((synth_tiny / "dataset.json").read_text())["files"].items()}
    assert got == want
    again = CaptureDataset(tmp_path / "again")
    assert again.content_hash == CaptureDataset(synth_tiny).content_hash
