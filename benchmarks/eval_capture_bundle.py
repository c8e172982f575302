"""The captured actor's models against models trained on its truth, seen from a held-out camera.

Shoots actor ``--actor`` with the 3-camera rig (``--frames`` frames, one take) and keeps
``--heldout`` out of everything that trains. Two arms then train the same face model and
neural renderer, with the same budget, on the same captured frames of the other cameras:

* **capture**: the dataset stage of ``avatar build`` on the capture folder alone (MediaPipe
  with its bias model, the fit, the extracted atlas and crops, estimated masks);
* **truth**: that dataset with what the capture stage estimates replaced by the actor's truth:
  the true head and atlas, the true pose and b, the painted mouth and eye crops and the true
  cameras. Frames, plates, masks, visemes and the split are the capture arm's, so the two arms
  differ only in what the capture stage costs.

On every ``--step``-th frame of the held-out camera each arm rasterizes I_orig from its face
parameters (through the held-out camera's recorded calibration for the capture arm, the true
camera for the truth arm), runs its renderer and composites over the camera's clean plate. The
scores against the captured frame: PSNR, SSIM and matte IoU as in docs/renderer.md, and the lip
landmark error: MediaPipe's 40 lip points on the composite against the same points on the
captured frame, in pixels. Both arms use a reduced budget of the cpu presets (``--face-steps``,
``--renderer-steps``; the cpu build trains 5000 and 6500), so the figures compare the arms, not
the shipped avatar.

    .venv/bin/python benchmarks/eval_capture_bundle.py --actor 2 --frames 500 --work runs/bundle2

Every stage keeps its output in ``--work`` and a rerun resumes (the trainers from their
checkpoints).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from eval_capture_heldout import without_camera  # noqa: E402
from machine import machine_line, write_json  # noqa: E402

from training.capture.dataset_stage import capture_to_dataset, square_crop  # noqa: E402
from training.capture.face_mesh import MediaPipeDetector  # noqa: E402
from training.capture.format import CameraCalibration, CaptureFolder  # noqa: E402
from training.capture.synth import synth_capture  # noqa: E402
from training.data.build import get_config  # noqa: E402
from training.data.dataset import MANIFEST, CaptureDataset, rehash_dataset  # noqa: E402
from training.step_loop import use_bf16  # noqa: E402

#: MediaPipe face mesh's outer and inner lip contours (20 points each).
LIPS = (61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 409, 270, 269, 267, 0, 37, 39, 40, 185,
        78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 415, 310, 311, 312, 13, 82, 81, 80, 191)


def true_cameras(truth: Path, names: list[str], size: int) -> dict:
    doc = json.loads((truth / "cameras.json").read_text())["cameras"]
    return {n: square_crop(CameraCalibration.model_validate(doc[n]).camera(), size)[1]
            for n in names}


def truth_dataset(capture_ds: Path, truth: Path, out: Path) -> Path:
    """A copy of ``capture_ds`` with the truth in place of the capture stage's estimates."""
    if (out / MANIFEST).is_file():
        return out
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(capture_ds, out)
    ds = CaptureDataset(out)
    for rel in ("head/mesh.npz", "textures/atlas.png"):
        shutil.copy(truth / rel, out / rel)
    cams = true_cameras(truth, list(ds.cameras), ds.size)
    (out / "cameras.json").write_text(json.dumps({n: c.as_dict() for n, c in cams.items()},
                                                 indent=1))  # fmt: skip
    for name in ds.take_names:
        src, dst = truth / "takes" / name, out / "takes" / name
        params = dict(np.load(dst / "params.npz"))
        with np.load(src / "params.npz") as true:
            params.update({k: true[k].astype(np.float32) for k in ("pose", "b")})
        np.savez(dst / "params.npz", **params)
        for region in ("mouth", "eyes"):
            crops = np.load(src / f"{region}.npy")[..., :3]
            if crops.shape != np.load(dst / f"{region}.npy", mmap_mode="r").shape:
                raise SystemExit(f"{src}/{region}.npy has shape {crops.shape}, the dataset's "
                                 f"crops another: the truth's atlas layout differs")  # fmt: skip
            np.save(dst / f"{region}.npy", crops)
    rehash_dataset(out, capture={**ds.manifest["capture"], "truth_arm": "head, atlas, pose, b, "
                   "crops and cameras replaced by the truth (benchmarks/eval_capture_bundle.py)"})
    return out


def train_arm(arm: Path, face_steps: int, renderer_steps: int) -> dict:
    """Face model, face artifacts, render pairs and renderer of one arm (each resumes)."""
    from training.configs import face_preset, renderer_preset
    from training.data.render_pairs import build_render_pairs
    from training.face_artifacts import write_face_artifacts
    from training.train_face import train_face
    from training.train_renderer import train_renderer

    data, t = arm / "dataset", {}
    t0 = time.perf_counter()
    if not (arm / "face" / "params.npz").is_file():
        train_face(data, arm / "face-run", face_preset("cpu", steps=face_steps),
                   head=CaptureDataset(data).head()[0], progress=False)  # fmt: skip
        write_face_artifacts(data, arm / "face-run", arm / "face")
    t["face_s"] = round(time.perf_counter() - t0, 1)
    if not (arm / "pairs" / "pairs.json").is_file():
        build_render_pairs(data, arm / "face", arm / "pairs", heldout=False, progress=False)
    t0 = time.perf_counter()
    s = renderer_steps / 6500  # the cpu preset's ramp and decay, scaled to the budget
    config = renderer_preset("cpu", steps=renderer_steps, ramp_start=round(5000 * s),
                             ramp_end=round(6000 * s), decay_every=max(1, round(1000 * s)))
    t["renderer_val"] = train_renderer(data, arm / "pairs", arm / "renderer-run", config,
                                       progress=False)  # fmt: skip
    t["renderer_s"] = round(time.perf_counter() - t0, 1)
    return t


def held_out(arm: Path, camera, rows: np.ndarray, frames: np.ndarray, plate: np.ndarray,
             masks: np.ndarray, detector) -> dict:
    """Scores of one arm's renderer (and its raw raster) on the held-out camera's ``rows``."""
    import torch

    from avatar_runtime.render.raster import RasterThread
    from training.evaluate.render_eval import evaluate_set
    from training.face_params import POSE, decode_params, load_params
    from training.models.renderer_unet import composite
    from training.train_face import load_face_model
    from training.train_renderer import load_renderer, to_tensor

    ds = CaptureDataset(arm / "dataset")
    head, atlas = ds.head()
    x = load_params(arm / "face" / "params.npz").x["take1"][rows]
    mouth, _ = load_face_model(arm / "face", "mouth")
    eyes, _ = load_face_model(arm / "face", "eyes")
    b, tm, te = decode_params(x, mouth, eyes)
    with RasterThread(head, atlas, camera, (ds.size, ds.size)) as gl:
        iorig = gl.render_batch(b, x[:, POSE], mouth=tm, eyes=te).rgba
    model, _ = load_renderer(arm / "renderer-run")
    model.eval()
    plates = np.broadcast_to(plate, frames.shape)
    scores = evaluate_set({"renderer": model}, lambda r: (iorig[r], frames[r], plates[r], masks[r]),
                          len(rows))  # fmt: skip
    with torch.no_grad():
        out = np.concatenate([
            (composite(model(to_tensor(iorig[i:i + 16])), to_tensor(plates[i:i + 16])).clamp(0, 1)
             .permute(0, 2, 3, 1).numpy() * 255 + 0.5).astype(np.uint8)
            for i in range(0, len(rows), 16)])  # fmt: skip
    got, want = detector.detect(out), detector.detect(frames)
    err = np.linalg.norm(got.points[:, LIPS, :2] - want.points[:, LIPS, :2], axis=-1).mean(-1)
    ok = np.isfinite(err)
    return {**scores, "lip_px": float(err[ok].mean()), "lip_px_median": float(np.median(err[ok])),
            "lip_frames": int(ok.sum()), "composites": out}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--actor", type=int, default=2)
    p.add_argument("--frames", type=int, default=500)
    p.add_argument("--heldout", default="cam0", help="the camera kept out (cam0: -45 degrees)")
    p.add_argument("--step", type=int, default=2)
    p.add_argument("--face-steps", type=int, default=1500)
    p.add_argument("--renderer-steps", type=int, default=2000)
    p.add_argument("--work", required=True, help="keeps every stage; a rerun resumes")
    p.add_argument("--picture", help="a JPEG of held-out frames: captured, capture arm, truth arm")
    p.add_argument("--json")
    args = p.parse_args(argv)
    config = replace(get_config("cpu"), takes=(args.frames,))
    work = Path(args.work)
    print(machine_line(), f"(bf16 autocast: {use_bf16(True)})", flush=True)
    t0 = time.perf_counter()
    if not (work / "capture" / "cameras.json").is_file():
        synth_capture(config, args.actor, work / "capture", progress=False)
    truth = work / "capture.truth"
    part = work / "part"
    if not (part / "cameras.json").is_file():
        without_camera(work / "capture", part, args.heldout)
    data = work / "capture-arm" / "dataset"
    if not (data / MANIFEST).is_file():
        shutil.rmtree(data, ignore_errors=True)
        capture_to_dataset(part, data, work / "capture-arm" / "dataset.work", size=config.size,
                           keyframe_every=25, static_keyframes=24, detector=MediaPipeDetector(),
                           config={"eval": "bundle"})  # fmt: skip
    truth_dataset(data, truth, work / "truth-arm" / "dataset")
    print(f"datasets: {time.perf_counter() - t0:.0f} s", flush=True)
    times = {}
    for arm in ("capture", "truth"):
        times[arm] = train_arm(work / f"{arm}-arm", args.face_steps, args.renderer_steps)
        print(f"{arm} arm trained: {times[arm]}", flush=True)
    full = CaptureFolder(work / "capture")
    rows = np.arange(0, args.frames, args.step)
    frames = full.takes["take1"].frames(args.heldout)[rows]
    plate = full.background(args.heldout)
    if frames.shape[1:3] != (config.size, config.size):
        raise SystemExit(f"the shoot's frames are {frames.shape[1:3]}, not {config.size} square")
    from training.capture.dataset_stage import estimate_masks

    masks = estimate_masks(frames, plate)
    cams = {"capture": square_crop(full.cameras[args.heldout], config.size)[1],
            "truth": true_cameras(truth, [args.heldout], config.size)[args.heldout]}
    detector = MediaPipeDetector()
    doc = {"machine": machine_line(), "actor": args.actor, "frames": args.frames,
           "heldout": args.heldout, "scored_frames": len(rows), "face_steps": args.face_steps,
           "renderer_steps": args.renderer_steps, "times": times, "arms": {}}  # fmt: skip
    pictures = {}
    for arm in ("capture", "truth"):
        r = held_out(work / f"{arm}-arm", cams[arm], rows, frames, plate, masks, detector)
        pictures[arm] = r.pop("composites")
        doc["arms"][arm] = r
    print(f"actor {args.actor}: {args.frames} frames at {config.size} px; trained without "
          f"{args.heldout}, scored on it every {args.step} frames ({len(rows)} frames); face "
          f"{args.face_steps} steps, renderer {args.renderer_steps} steps")
    print("| arm | model | PSNR | SSIM | matte IoU | lip landmarks (mean / median px) |")
    print("|---|---|---|---|---|---|")
    for arm, r in doc["arms"].items():
        for model in ("raster", "renderer"):
            s = r[model]
            lips = f"{r['lip_px']:.2f} / {r['lip_px_median']:.2f}" if model == "renderer" else ""
            print(f"| {arm} | {model} | {s['psnr']:.2f} dB | {s['ssim']:.4f} | {s['iou']:.4f} "
                  f"| {lips} |")
    gap = doc["arms"]["truth"]["renderer"]["psnr"] - doc["arms"]["capture"]["renderer"]["psnr"]
    doc["psnr_gap_db"] = gap
    print(f"the capture arm's renderer is {gap:.2f} dB below the truth arm's (goal: within 1.5)")
    if args.picture:
        from PIL import Image

        pick = np.linspace(0, len(rows) - 1, 4).round().astype(int)
        grid = np.concatenate([np.concatenate([frames[i], pictures["capture"][i],
                                               pictures["truth"][i]], axis=0) for i in pick], 1)
        Path(args.picture).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(grid).save(args.picture, quality=90)
    if args.json:
        write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
