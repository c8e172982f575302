"""The ``presets`` stage of ``avatar build``: style presets found without labels, then named.

A capture has no style labels, so the presets are k-means clusters of the training windows'
z_style (``training.style_presets.find_presets``), numbered ``style-1`` ... in cluster order.
The clustering is seeded, so the same animation model gives the same clusters. A person names
them after watching the built avatar speak in each (``avatar build ... --preset-name
style-3=happy``); a rerun with other names redoes only this stage, the export and the proof.
The preset named ``neutral`` becomes the origin the others are pushed from (``apply_strength``)
and the bundle's default style.

Each entry of ``<work>/presets/presets.json`` keeps its ``cluster`` number, so the evaluator
(``benchmarks/eval_build.py``) finds the cluster behind a named preset.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from avatar_runtime.bundle.manifest import NAME_PATTERN
from avatar_runtime.errors import ParameterError


def parse_preset_names(pairs: list[str]) -> dict[str, str]:
    """``["style-3=happy", ...]`` -> ``{"style-3": "happy", ...}``, checked: each cluster named
    once, each name given once and fit for a manifest (lower case, digits, ``_`` and ``-``)."""
    names: dict[str, str] = {}
    for pair in pairs:
        cluster, sep, name = pair.partition("=")
        cluster, name = cluster.strip(), name.strip()
        if not sep or not cluster or not name:
            raise ParameterError(f"--preset-name {pair!r}: write CLUSTER=NAME, e.g. style-3=happy")
        if not re.match(NAME_PATTERN, name):
            raise ParameterError(f"--preset-name {pair!r}: a preset name is 1-64 of a-z, 0-9, "
                                 "'_' and '-', starting with a letter or digit")  # fmt: skip
        if cluster in names:
            raise ParameterError(f"--preset-name names {cluster} twice")
        if name in names.values():
            raise ParameterError(f"--preset-name gives the name {name!r} to two presets")
        names[cluster] = name
    return names


def cluster_names(k: int) -> list[str]:
    """The unnamed presets of ``k`` clusters, in cluster order: ``style-1`` ... ``style-<k>``."""
    return [f"style-{i + 1}" for i in range(k)]


def check_preset_names(clusters: list[str], names: dict[str, str]) -> None:
    """Refuse ``names`` for a build with these ``clusters``: a cluster it does not have, or a
    name that another, unnamed preset keeps; the message lists the build's presets."""
    unknown = sorted(set(names) - set(clusters))
    if unknown:
        raise ParameterError(f"--preset-name: this build has no preset {', '.join(unknown)}; "
                             f"its presets are {', '.join(clusters)}")  # fmt: skip
    final = [names.get(n, n) for n in clusters]
    clash = sorted({n for n in final if final.count(n) > 1})
    if clash:
        raise ParameterError(f"--preset-name: {', '.join(clash)} would name two presets; name "
                             "the preset that has it too")  # fmt: skip


def rename_presets(presets: dict[str, dict], names: dict[str, str]) -> dict[str, dict]:
    """``presets`` (keyed ``style-<i>``) with the clusters in ``names`` under their new names,
    in cluster order (``check_preset_names`` first)."""
    check_preset_names(list(presets), names)
    out = {}
    for old, entry in presets.items():
        new = names.get(old, old)
        desc = entry["description"] + (f"; named {new} at build time" if new != old else "")
        out[new] = {**entry, "description": desc}
    return out


def build_presets(work: Path, params, most: int, names: dict[str, str]) -> dict[str, Any]:
    """Cluster, name and push the presets of the build's shipped animation model
    (``<work>/animation``) into ``<work>/presets/presets.json``; returns the stage's info."""
    from training.animation_infer import load_animation_models
    from training.style_presets import (
        apply_strength,
        find_presets,
        script_visemes,
        training_windows,
    )

    models, _ = load_animation_models(work / "animation", "animation")
    found = find_presets(models, params, k=None,
                         k_max=max(1, min(most, len(training_windows(params)))))
    k = len(found.z_style)
    sizes = np.bincount(found.assign, minlength=k)
    how = (f"k = {k} by the best silhouette, {found.silhouettes[k]:.3f}" if found.silhouettes
           else "too few windows to choose k")
    presets = {name: {"z_style": [float(v) for v in found.z_style[i]],
                      "point_2d": [float(v) for v in found.point_2d[i]], "cluster": i + 1,
                      "description": f"k-means cluster {i + 1} of {sizes[i]} training windows "
                                     f"({how})"}
               for i, name in enumerate(cluster_names(k))}  # fmt: skip
    presets = apply_strength(models, rename_presets(presets, names), script_visemes(params))
    out = work / "presets"
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "presets.partial"
    tmp.write_text(json.dumps(presets, indent=2) + "\n")
    tmp.replace(out / "presets.json")
    return {"presets": k, "names": dict(names),
            "silhouettes": {str(q): round(s, 3) for q, s in found.silhouettes.items()}}
