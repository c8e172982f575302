"""Evaluation: is the idle face alive? Blinks and head motion of the session's idle, with and
without the motion bank, beside the captured actor (the training takes' own parameters).

Blink: the eye decoder's blendshape weights projected on the head's blink_l + blink_r
expression; a frame blinks when that is above 0.5. Head motion: the standard deviation of the
pose rotation (radians) and its mean frame-to-frame change. Runtime only (no torch):

    .venv/bin/python benchmarks/eval_idle.py [--bundle avatars/default] [--frames 1500]
"""

from __future__ import annotations

import argparse

import numpy as np
from machine import machine_line  # benchmarks/machine.py (scripts run from their folder)

from avatar_runtime.animation.animator import Animator
from avatar_runtime.animation.motion import MotionBank
from avatar_runtime.bundle import Role, load_bundle
from avatar_runtime.render.head import HeadModel
from avatar_runtime.session.track import Track


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", default="avatars/default")
    parser.add_argument("--params", default="artifacts/face/params.npz",
                        help="the captured actor's per-frame parameters (the baseline)")
    parser.add_argument("--frames", type=int, default=1500)
    args = parser.parse_args()
    print(machine_line())
    with load_bundle(args.bundle) as b:
        head = HeadModel.load_npz(b.path_of(b.manifest.head.mesh))
        names = head.expression_names
        d = head.expr_to_b[names.index("blink_l")] + head.expr_to_b[names.index("blink_r")]
        eyes = b.model(Role.FACE_EYES_DECODER)
        animator = Animator(b.model(Role.ANIMATION_NET), b.model(Role.EYES_PRIOR_DECODER),
                            b.model(Role.POSE_PRIOR_DECODER))
        bank = MotionBank.load(b.path_of(b.manifest.motion_bank), animator.fields)

        def stats(x: np.ndarray) -> tuple[float, float, float]:
            w = np.concatenate([  # in chunks: the decoder also makes each frame's texture
                eyes(z_eyes=np.ascontiguousarray(x[i : i + 128, 256:512], np.float32))["b_eyes"]
                for i in range(0, len(x), 128)])
            closed = w @ d / (d @ d)
            rot = x[:, 512:515]
            return (float((closed > 0.5).mean()), float(rot.std(axis=0).mean()),
                    float(np.abs(np.diff(rot, axis=0)).mean()))

        with np.load(args.params, allow_pickle=False) as f:
            takes = [str(t) for t in f["takes"]]
            actor = np.concatenate([f[f"x.{t}"].astype(np.float32) for t in takes])
        rows = [("captured actor (training takes)", stats(actor))]
        for name, preset in b.manifest.styles.items():
            z = np.asarray(preset.z_style, np.float32)
            for label, motion in (("motion bank", bank), ("net alone", None)):
                track = Track(animator, z, motion=motion, seed=0)
                x = np.stack([f.params for f in track.advance(args.frames)])
                rows.append((f"idle, {name}, {label}", stats(x[25:])))
    print(f"{'source':44s} {'blink frames':>12s} {'rot std (rad)':>14s} {'rot step':>9s}")
    for label, (blink, std, step) in rows:
        print(f"{label:44s} {blink:12.1%} {std:14.4f} {step:9.5f}")


if __name__ == "__main__":
    main()
