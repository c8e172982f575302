"""The capture stage's fit against an actor's truth: pose, translation and b errors.

Shoots actor ``--actor`` (``avatar synth --actor``; default the development actor, 1), runs
the MediaPipe detector on every camera's video, and fits shape, pose and b with the recorded
(slightly wrong) calibration. Beside it, in the same run, the baseline the detector is judged
against: the same mapped vertices projected from the truth through the true cameras, plus
Gaussian noise of ``--noise-px``. Each fit runs with every ``--jacobian`` (the analytic one and
the finite differences it replaced, by default), timed. It prints the machine and a table
(docs/capture.md)::

    .venv/bin/python benchmarks/eval_capture_fit.py --config tiny
    .venv/bin/python benchmarks/eval_capture_fit.py --config cpu --frames 250

Use the held-out actor (2) only for the final evaluation, never to tune.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from machine import machine_line  # noqa: E402

from avatar_runtime.render.camera import rotation_matrix  # noqa: E402
from avatar_runtime.render.head import HeadModel  # noqa: E402
from training.capture.bias import load_bias  # noqa: E402
from training.capture.correspondence import load_correspondence  # noqa: E402
from training.capture.face_mesh import MediaPipeDetector  # noqa: E402
from training.capture.fit import FitConfig, fit_take, undistort_points  # noqa: E402
from training.capture.format import CameraCalibration, CaptureFolder  # noqa: E402
from training.capture.synth import synth_capture  # noqa: E402
from training.data.build import get_config  # noqa: E402
from training.head.build import build_head  # noqa: E402
from training.head.identity import DEV_ACTOR  # noqa: E402


def errors(pose: np.ndarray, b: np.ndarray, truth: dict) -> dict:
    rot = np.array([np.degrees(np.arccos(np.clip(
        (np.trace(rotation_matrix(p) @ rotation_matrix(q).T) - 1) / 2, -1, 1)))
        for p, q in zip(pose[:, :3], truth["pose"][:, :3], strict=True)])  # fmt: skip
    t_mm = np.linalg.norm(pose[:, 3:] - truth["pose"][:, 3:], axis=1) * 1000
    return {"rot_mean_deg": float(rot.mean()), "rot_max_deg": float(rot.max()),
            "t_mean_mm": float(t_mm.mean()),
            "b_rmse": float(np.sqrt(np.mean((b - truth["b"]) ** 2)))}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--actor", type=int, default=DEV_ACTOR)
    p.add_argument("--config", default="tiny", choices=("tiny", "cpu"))
    p.add_argument("--frames", type=int, help="frames of the one take (default: the preset's)")
    p.add_argument("--noise-px", type=float, default=1.0)
    p.add_argument("--jacobian", nargs="+", default=["analytic", "2-point"],
                   choices=("analytic", "2-point", "3-point"),
                   help="the fit's Jacobians to compare (FitConfig.jacobian; 2-point: the "
                        "finite differences it used before)")
    p.add_argument("--json", help="also write the figures here")
    args = p.parse_args(argv)
    config = get_config(args.config)
    if args.frames:
        config = replace(config, takes=(args.frames,))
    else:
        config = replace(config, takes=config.takes[:1])
    print(machine_line())
    with tempfile.TemporaryDirectory(prefix="eval-capture-") as tmp:
        t0 = time.perf_counter()
        summary = synth_capture(config, args.actor, Path(tmp) / "capture", progress=False)
        shoot_s = time.perf_counter() - t0
        folder = CaptureFolder(summary["capture"])
        truth_dir = Path(summary["truth"])
        take = folder.takes["take1"]
        truth = dict(np.load(truth_dir / "takes" / "take1" / "params.npz"))
        true_head = HeadModel.load_npz(truth_dir / "head" / "mesh.npz")
        true_cams = {n: CameraCalibration.model_validate(c).camera() for n, c in
                     json.loads((truth_dir / "cameras.json").read_text())["cameras"].items()}
        lm, vertices, weights = load_correspondence("mediapipe-478")
        detector = MediaPipeDetector()
        t0 = time.perf_counter()
        detected, detector_px = {}, {}
        local = true_head.vertices[vertices][None] + np.einsum(
            "tk,kpd->tpd", truth["b"], true_head.blendshapes[:, vertices])  # fmt: skip
        projected = {}
        for name in folder.cameras:
            found = detector.detect(take.frames(name))
            cal = folder.calibration.cameras[name]
            detected[name] = undistort_points(found.points, np.asarray(cal.K),
                                              np.asarray(cal.dist))[:, lm]  # fmt: skip
            projected[name] = np.stack([true_cams[name].project(
                local[i] @ rotation_matrix(q[:3]).T + q[3:]) for i, q in enumerate(truth["pose"])])
            d = np.linalg.norm(detected[name] - projected[name], axis=-1)
            detector_px[name] = {"found": float(found.found.mean()),
                                 "median_px": float(np.nanmedian(d))}  # fmt: skip
        detect_s = time.perf_counter() - t0
        head, _, _ = build_head()
        rows = {}
        rng = np.random.default_rng(0)
        noisy = {n: v + rng.normal(0, args.noise_px, v.shape) for n, v in projected.items()}
        bias = load_bias("mediapipe-478", len(lm))
        for label, cams, obs, b_model in (
                ("MediaPipe, recorded calibration", folder.cameras, detected, None),
                ("MediaPipe with the detector bias model, recorded calibration", folder.cameras,
                 detected, bias),
                (f"truth + {args.noise_px:g} px noise, true cameras", true_cams, noisy, None)):
            for jac in args.jacobian:
                t0 = time.perf_counter()
                fit = fit_take(cams, obs, head, vertices, weights=weights, bias=b_model,
                               config=FitConfig(jacobian=jac))  # fmt: skip
                rows[f"{label}, {jac} Jacobian"] = errors(fit.pose, fit.b, truth) | {
                    "fit_s": round(time.perf_counter() - t0, 1), "nfev": fit.nfev,
                    "shape_at_bound": int(np.sum(np.abs(fit.shape) > 1.99))}  # fmt: skip
    n = summary["takes"][0]["n_frames"]
    print(f"actor {args.actor}, {args.config}: {n} frames, {len(folder.cameras)} cameras at "
          f"{config.size} px; shoot {shoot_s:.0f} s, detection {detect_s:.0f} s; "
          f"{len(lm)} mapped landmarks")  # fmt: skip
    for name, d in detector_px.items():
        print(f"  {name}: face found in {100 * d['found']:.0f} % of frames, a median "
              f"{d['median_px']:.2f} px from the truth")  # fmt: skip
    print("| landmarks | rotation mean / max | b RMSE | translation mean | fit |")
    print("|---|---|---|---|---|")
    for label, r in rows.items():
        print(f"| {label} | {r['rot_mean_deg']:.2f}° / {r['rot_max_deg']:.2f}° | "
              f"{r['b_rmse']:.3f} | {r['t_mean_mm']:.1f} mm | {r['fit_s']} s, "
              f"{r['shape_at_bound']} of 10 proportions at their bound |")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine_line(), "actor": args.actor,
                                               "config": args.config, "frames": n,
                                               "detector": detector_px, "rows": rows},
                                              indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
