"""Print the runtime dependencies of pyproject.toml, one per line (the images' pip layer).

    python scripts/runtime_requirements.py pyproject.toml [--gpu] > requirements.txt

No extras: the server image has no torch. ``--gpu`` swaps onnxruntime for onnxruntime-gpu (the
CUDA image). Reading pyproject keeps the images and ``make install`` on one list.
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


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    print("\n".join(requirements(args[0] if args else "pyproject.toml",
                                 gpu="--gpu" in sys.argv)))
