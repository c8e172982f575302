"""Which files of a synthetic dataset change with the CPU's code paths (docs/dataset.md).

    .venv/bin/python scripts/repro_dataset.py [--config tiny] [--out runs/repro]

Builds the same preset and seed once per variant, each in its own process, and compares every
file's sha256 (the manifest's ``files``) with the first build's:

* ``again``: the same again (is one machine deterministic?);
* ``numpy-sse``: numpy with its AVX2/FMA3/AVX-512 kernels disabled (``NPY_DISABLE_CPU_FEATURES``
  of its ``X86_V3`` group and above), the code path of a CPU without them;
* ``openblas-sandybridge``: numpy's OpenBLAS with the kernels of a CPU without AVX2
  (``OPENBLAS_CORETYPE``; a Xeon would pick SkylakeX's AVX-512 ones, this EPYC Haswell's);
* ``llvmpipe-128``: llvmpipe with 128-bit vectors (``LP_NATIVE_VECTOR_WIDTH``) instead of the
  machine's widest;
* ``one-thread``: every thread pool at 1 (``OMP_NUM_THREADS`` and friends).

It prints one line per variant: the files that differ (grouped by kind) and how many bytes of
the differing arrays differ, so a figure says whether a difference is a few pixels or all.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NUMPY_SIMD = "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"
"""numpy 2.4's dispatch groups above its X86_V2 baseline (AVX2 and FMA3 are in X86_V3)."""
VARIANTS = {
    "again": {},
    "numpy-sse": {"NPY_DISABLE_CPU_FEATURES": NUMPY_SIMD},
    "openblas-sandybridge": {"OPENBLAS_CORETYPE": "Sandybridge"},
    "llvmpipe-128": {"LP_NATIVE_VECTOR_WIDTH": "128"},
    "one-thread": {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                   "LP_NUM_THREADS": "1"},
}
BUILD = ("import sys; from pathlib import Path; from training.data.build import build_dataset, "
         "get_config; build_dataset(get_config(sys.argv[1]), Path(sys.argv[2]), progress=False)")


def build(config: str, out: Path, env: dict[str, str]) -> dict[str, str]:
    """Build ``config`` into ``out`` in a fresh process with ``env``; its files' sha256."""
    if not (out / "dataset.json").is_file():
        subprocess.run([sys.executable, "-c", BUILD, config, str(out)], cwd=ROOT, check=True,
                       env=os.environ | env)
    files = json.loads((out / "dataset.json").read_text())["files"]
    return {rel: entry["sha256"] for rel, entry in files.items()}


def differing_bytes(a: Path, b: Path) -> float:
    """Share of bytes that differ between two files of one size (1.0 if sizes differ)."""
    x, y = a.read_bytes(), b.read_bytes()
    if len(x) != len(y):
        return 1.0
    return sum(p != q for p, q in zip(x, y, strict=True)) / max(1, len(x))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "repro")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS))
    args = ap.parse_args()
    from avatar_runtime.session.capacity import cpu_model

    print(f"machine: {cpu_model()}, {os.cpu_count()} cores; preset {args.config}", flush=True)
    base_dir = args.out / "base"
    base = build(args.config, base_dir, {})
    report = {}
    for name in args.variants:
        d = args.out / name
        try:
            got = build(args.config, d, VARIANTS[name])
        except subprocess.CalledProcessError as err:  # e.g. llvmpipe-128 aborts on the EPYC
            report[name] = {"build_failed": str(err.returncode)}
            print(f"{name}: the build failed ({err.returncode})", flush=True)
            continue
        diff = sorted(rel for rel in base if got.get(rel) != base[rel])
        kinds = Counter(Path(rel).name.split("_")[0].split(".")[0] for rel in diff)
        shares = {rel: round(differing_bytes(base_dir / rel, d / rel), 6) for rel in diff[:8]}
        report[name] = {"differ": diff, "kinds": dict(kinds), "byte_share": shares}
        print(f"{name}: {len(diff)} of {len(base)} files differ {dict(kinds)} {shares}",
              flush=True)
    (args.out / "report.json").write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
