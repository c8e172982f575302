"""The capture stage seen from a camera it never used: raster PSNR on a held-out view.

Shoots actor ``--actor`` with the 3-camera rig and builds the dataset from a capture folder
without ``--heldout`` (the dataset stage of ``avatar build``: MediaPipe, the fit, the textures).
Then, on every ``--step``-th frame of the held-out camera, it rasterizes

* the **capture**: the fitted head, its extracted atlas and per-frame crops, at the fitted pose
  and b, through the held-out camera's *recorded* calibration;
* the **truth**: the actor's true head, atlas and painted crops at the true pose and b, through
  the true camera;

composites each over the camera's clean plate and scores it against the captured frame (PSNR
over the union of both heads' raster masks, and over the whole frame). This is I_orig, the
neural renderer's input, not a trained renderer's output: it measures the geometry and
textures the capture stage hands to training, before any model learns to correct them.

    .venv/bin/python benchmarks/eval_capture_heldout.py --actor 2 --frames 250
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

from machine import machine_line, write_json  # noqa: E402

from avatar_runtime.render.head import HeadModel, load_atlas  # noqa: E402
from avatar_runtime.render.raster import RasterThread  # noqa: E402
from training.capture.dataset_stage import capture_to_dataset, load_fit  # noqa: E402
from training.capture.face_mesh import MediaPipeDetector  # noqa: E402
from training.capture.format import CameraCalibration, CaptureFolder  # noqa: E402
from training.capture.synth import synth_capture  # noqa: E402
from training.data.build import get_config  # noqa: E402
from training.data.dataset import CaptureDataset  # noqa: E402


def without_camera(src: Path, dst: Path, camera: str) -> Path:
    """A copy of a capture folder without ``camera``."""
    import shutil

    keep = [c for c in json.loads((src / "cameras.json").read_text())["cameras"] if c != camera]
    shutil.copytree(src, dst, ignore=lambda d, names: [
        n for n in names if Path(n).stem == camera])  # fmt: skip
    doc = json.loads((dst / "cameras.json").read_text())
    doc["cameras"] = {c: doc["cameras"][c] for c in keep}
    (dst / "cameras.json").write_text(json.dumps(doc))
    return dst


def raster(head, atlas, cam, b, pose, mouth, eyes) -> np.ndarray:
    with RasterThread(head, atlas, cam, (cam.width, cam.height)) as gl:
        return gl.render_batch(b, pose, mouth=mouth, eyes=eyes).rgba


def score(rgba: np.ndarray, plate: np.ndarray, frames: np.ndarray, region: np.ndarray) -> dict:
    a = rgba[..., 3:] / 255.0
    out = rgba[..., :3] * a + plate[None] * (1 - a)
    err = (out - frames.astype(np.float64)) ** 2
    return {"psnr_head": float(10 * np.log10(255**2 / err[region].mean())),
            "psnr_frame": float(10 * np.log10(255**2 / err.mean()))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--actor", type=int, default=1)
    p.add_argument("--frames", type=int, default=250)
    p.add_argument("--heldout", default="cam0", help="the camera kept out (cam0: -45 degrees)")
    p.add_argument("--step", type=int, default=5)
    p.add_argument("--json")
    args = p.parse_args(argv)
    config = replace(get_config("cpu"), takes=(args.frames,))
    print(machine_line())
    with tempfile.TemporaryDirectory(prefix="eval-heldout-") as tmp:
        tmp = Path(tmp)
        summary = synth_capture(config, args.actor, tmp / "capture", progress=False)
        truth = Path(summary["truth"])
        full = CaptureFolder(tmp / "capture")
        part = without_camera(tmp / "capture", tmp / "part", args.heldout)
        t0 = time.perf_counter()
        capture_to_dataset(part, tmp / "ds", tmp / "ds.work", size=config.size, keyframe_every=10,
                           static_keyframes=12, detector=MediaPipeDetector(),
                           config={"eval": "heldout"})  # fmt: skip
        stage_s = time.perf_counter() - t0
        ds = CaptureDataset(tmp / "ds")
        head, atlas = ds.head()
        take = ds.take("take1")
        fit = load_fit(tmp / "ds.work" / "fit" / "take1.npz")
        rows = np.arange(0, args.frames, args.step)
        frames = full.takes["take1"].frames(args.heldout)[rows]
        plate = full.background(args.heldout).astype(np.float64)
        recorded = full.cameras[args.heldout]
        true_cam = CameraCalibration.model_validate(json.loads(
            (truth / "cameras.json").read_text())["cameras"][args.heldout]).camera()
        params = dict(np.load(truth / "takes" / "take1" / "params.npz"))
        got = raster(head, atlas, recorded, fit.b[rows], fit.pose[rows],
                     np.asarray(take.mouth[rows]), np.asarray(take.eyes[rows]))  # fmt: skip
        want = raster(HeadModel.load_npz(truth / "head" / "mesh.npz"),
                      load_atlas(truth / "textures" / "atlas.png"), true_cam, params["b"][rows],
                      params["pose"][rows], np.load(truth / "takes" / "take1" / "mouth.npy")[rows],
                      np.load(truth / "takes" / "take1" / "eyes.npy")[rows])  # fmt: skip
        region = (got[..., 3] > 0) | (want[..., 3] > 0)
        doc = {"machine": machine_line(), "actor": args.actor, "frames": args.frames,
               "heldout": args.heldout, "scored_frames": len(rows),
               "stage_s": round(stage_s, 1), "cameras_used": list(ds.cameras),
               "capture": score(got, plate, frames, region),
               "truth": score(want, plate, frames, region)}  # fmt: skip
        # the captured frame itself has what no raster has (hair strands, shadow, rim light)
        doc["mask_iou"] = float(((got[..., 3] > 0) & (want[..., 3] > 0)).sum() / region.sum())
    print(f"actor {args.actor}: {args.frames} frames at {config.size} px, built from "
          f"{', '.join(doc['cameras_used'])}; scored on {args.heldout} every {args.step} frames")
    print("| I_orig on the held-out camera | PSNR over the heads | PSNR over the frame |")
    print("|---|---|---|")
    for label, key in (("from the capture (fit, extracted textures, recorded calibration)",
                        "capture"), ("from the truth (true head, textures, pose, camera)",
                                     "truth")):  # fmt: skip
        r = doc[key]
        print(f"| {label} | {r['psnr_head']:.2f} dB | {r['psnr_frame']:.2f} dB |")
    print(f"raster masks' IoU, capture against truth: {doc['mask_iou']:.3f}; dataset stage "
          f"{doc['stage_s']} s")
    if args.json:
        write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
