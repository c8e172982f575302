"""The capture stage against an actor's truth: fit, textures, keyframe spacing, one camera.

Shoots actor ``--actor`` (``avatar synth --actor``) and runs the dataset stage of ``avatar
build`` on the capture folder alone (MediaPipe landmarks, the fit, the aligner, the textures).
Then, against the truth folder, it prints (docs/capture.md):

* the fit: rotation error (degrees), translation error (mm) and b RMSE per frame;
* texture PSNR of the extracted mouth and eye crops against the painted truth, and of the static
  atlas over the texels a camera saw; beside them, in the same run, the same extraction from
  the *true* geometry and cameras (what the fit costs the textures);
* keyframe spacing against crop PSNR and the time of the textures;
* the most frontal camera alone (a webcam) beside all of them.

    .venv/bin/python benchmarks/eval_capture.py --actor 1 --config tiny
    .venv/bin/python benchmarks/eval_capture.py --actor 2 --config cpu --frames 250 \\
        --keyframes 5,10,25,50 --picture docs/capture/fit_overlay.jpg --json runs/eval-capture.json

The held-out actor (2) is for the final evaluation only: nothing is tuned on it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from eval_capture_fit import errors  # noqa: E402
from machine import machine_line, write_json  # noqa: E402

from avatar_runtime.render.head import HeadModel, load_atlas  # noqa: E402
from training.capture.dataset_stage import (  # noqa: E402
    Crops,
    capture_to_dataset,
    load_fit,
    views_at,
)
from training.capture.face_mesh import MediaPipeDetector  # noqa: E402
from training.capture.fit import FitResult  # noqa: E402
from training.capture.format import CameraCalibration, CaptureFolder  # noqa: E402
from training.capture.synth import synth_capture  # noqa: E402
from training.capture.texture import TextureExtractor, View  # noqa: E402
from training.data.build import get_config  # noqa: E402
from training.data.dataset import CaptureDataset  # noqa: E402

STATIC = 12


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(255.0**2 / np.mean((a.astype(np.float64) - b) ** 2)))


def crops_psnr(ex, fit, views_of, n, static, keyframe_every, reference, truth_dir) -> dict:
    """Crop PSNR against the truth's crops over every frame, and the seconds it took."""
    rects = {r: getattr(ex.head, f"{r}_rect").pixels(*ex.head.atlas_size) for r in ("mouth",
                                                                                      "eyes")}
    crops = Crops(ex, rects, keyframe_every, reference)
    truth = {r: np.load(truth_dir / "takes" / "take1" / f"{r}.npy", mmap_mode="r") for r in rects}
    sq = {r: 0.0 for r in rects}
    t0 = time.perf_counter()
    for i in range(n):
        got = crops.frame(fit, views_of, i, n, static)
        for r in rects:
            sq[r] += np.mean((got[r].astype(np.float64) - truth[r][i]) ** 2)
    seconds = time.perf_counter() - t0
    return {**{f"{r}_psnr": float(10 * np.log10(255.0**2 / (sq[r] / n))) for r in rects},
            "seconds": round(seconds, 1)}  # fmt: skip


def atlas_psnr(atlas: np.ndarray, truth_atlas: np.ndarray, ex: TextureExtractor,
               seen: np.ndarray | None = None) -> float:  # fmt: skip
    t = ex.texels
    keep = np.ones(len(t.tri), bool) if seen is None else seen
    return psnr(atlas[t.ys[keep], t.xs[keep], :3], truth_atlas[t.ys[keep], t.xs[keep], :3])


def run_stage(capture: Path, out: Path, size: int, keyframe_every: int, detector) -> dict:
    t0 = time.perf_counter()
    manifest = capture_to_dataset(capture, out, out.with_name(out.name + ".work"), size=size,
                                  keyframe_every=keyframe_every, static_keyframes=STATIC,
                                  detector=detector, config={"eval": True})  # fmt: skip
    return {"manifest": manifest, "seconds": round(time.perf_counter() - t0, 1)}


def one_camera_folder(src: Path, dst: Path, camera: str) -> Path:
    """A copy of a capture folder with one camera (a webcam's capture)."""
    shutil.copytree(src, dst, ignore=lambda d, names: [
        n for n in names if (n.endswith(".mp4") or n.endswith(".png") or n.endswith(".json"))
        and Path(n).stem not in (camera, "cameras", "capture")])  # fmt: skip
    doc = json.loads((dst / "cameras.json").read_text())
    doc["cameras"] = {camera: doc["cameras"][camera]}
    (dst / "cameras.json").write_text(json.dumps(doc))
    return dst


def overlay(path: Path, folder: CaptureFolder, head: HeadModel, atlas: np.ndarray,
            fit: FitResult, frames_at: list[int], scale: int = 2) -> None:  # fmt: skip
    """Per frame (rows) and view (columns): the frame, with the fitted head rasterized from
    that camera blended over it at half strength and the landmarks' vertices as dots."""
    from PIL import Image, ImageDraw

    from avatar_runtime.render.raster import RasterThread
    from training.capture.correspondence import load_correspondence
    from training.capture.texture import _Seen, posed

    _, vertices, _ = load_correspondence("mediapipe-478")
    take = folder.takes["take1"]
    frames = {c: take.frames(c) for c in folder.cameras}
    rows = []
    for i in frames_at:
        world, normals = posed(head, fit.b[i], fit.pose[i])
        tiles = []
        for c, cam in folder.cameras.items():
            with RasterThread(head, atlas, cam, (cam.width, cam.height)) as gl:
                rgba = gl.render(fit.b[i], fit.pose[i]).rgba[0]
            a = (rgba[..., 3:] > 0) * 0.5
            mixed = (frames[c][i] * (1 - a) + rgba[..., :3] * a).astype(np.uint8)
            im = Image.fromarray(mixed).resize((cam.width * scale, cam.height * scale))
            dist = np.asarray(folder.calibration.cameras[c].dist)
            px = _Seen(View(cam, dist, frames[c][i]), world[vertices]).px
            eye = -cam.rotation.T @ cam.translation
            front = ((eye - world[vertices]) * normals[vertices]).sum(1) > 0
            draw = ImageDraw.Draw(im)
            for (x, y), ok in zip(px * scale + scale / 2, front, strict=True):
                if ok:
                    draw.ellipse([x - 1, y - 1, x + 1, y + 1], fill=(40, 255, 90))
            tiles.append(im)
        rows.append(tiles)
    w, h = rows[0][0].size
    sheet = Image.new("RGB", (w * len(rows[0]), h * len(rows)))
    for r, tiles in enumerate(rows):
        for c, im in enumerate(tiles):
            sheet.paste(im, (c * w, r * h))
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path, quality=88)


def main(argv: list[str] | None = None) -> int:
    from training.head.identity import DEV_ACTOR

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--actor", type=int, default=DEV_ACTOR)
    p.add_argument("--config", default="tiny", choices=("tiny", "cpu"))
    p.add_argument("--frames", type=int, help="frames of the one take (default: the preset's)")
    p.add_argument("--keyframe-every", type=int, default=10)
    p.add_argument("--keyframes", default="", help="spacings to sweep, e.g. 5,10,25,50")
    p.add_argument("--picture", help="write the fitted-mesh overlay here")
    p.add_argument("--json", help="also write the figures here")
    args = p.parse_args(argv)
    config = get_config(args.config)
    config = replace(config, takes=(args.frames,) if args.frames else config.takes[:1])
    print(machine_line())
    doc: dict = {"machine": machine_line(), "actor": args.actor, "config": args.config}
    detector = MediaPipeDetector()
    with tempfile.TemporaryDirectory(prefix="eval-capture-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        summary = synth_capture(config, args.actor, tmp / "capture", progress=False)
        doc["shoot_s"] = round(time.perf_counter() - t0, 1)
        truth_dir = Path(summary["truth"])
        truth = dict(np.load(truth_dir / "takes" / "take1" / "params.npz"))
        truth_atlas = load_atlas(truth_dir / "textures" / "atlas.png")
        true_head = HeadModel.load_npz(truth_dir / "head" / "mesh.npz")
        folder = CaptureFolder(tmp / "capture")
        n = folder.takes["take1"].n_frames
        frames = {c: folder.takes["take1"].frames(c) for c in folder.cameras}
        rows = {}
        for label, capture in (("all cameras", tmp / "capture"),
                               ("front camera alone", None)):  # fmt: skip
            if capture is None:
                front = rows["all cameras"]["reference_camera"]
                capture = one_camera_folder(tmp / "capture", tmp / "webcam", front)
            got = run_stage(capture, tmp / f"ds-{len(rows)}", config.size, args.keyframe_every,
                            detector)  # fmt: skip
            info = got["manifest"]["capture"]
            ds = CaptureDataset(tmp / f"ds-{len(rows)}")
            take = ds.take("take1")
            head, atlas = ds.head()
            ex = TextureExtractor(head)
            mouth_truth = np.load(truth_dir / "takes" / "take1" / "mouth.npy")
            eyes_truth = np.load(truth_dir / "takes" / "take1" / "eyes.npy")
            rows[label] = {**errors(take.pose, take.b, truth),
                           "mouth_psnr": psnr(np.asarray(take.mouth), mouth_truth),
                           "eyes_psnr": psnr(np.asarray(take.eyes), eyes_truth),
                           "atlas_psnr_seen": atlas_psnr(atlas, truth_atlas, ex, np.load(
                               tmp / f"ds-{len(rows)}.work" / "atlas_seen.npy")),
                           "atlas_seen": info["atlas_seen"], "stage_s": got["seconds"],
                           "reference_camera": info["reference_camera"],
                           "fit_rms_px": info["fit_rms_px"]["take1"]}  # fmt: skip
            print(f"{label}: {json.dumps(rows[label])}", flush=True)
        doc["rows"] = rows
        # the textures from the true geometry and cameras, same extraction
        true_cams = {c: CameraCalibration.model_validate(v).camera() for c, v in
                     json.loads((truth_dir / "cameras.json").read_text())["cameras"].items()}
        true_fit = FitResult(truth["pose"], truth["b"], np.zeros(10), np.zeros(n), 0.0, 0)
        ex_true = TextureExtractor(true_head)
        ref = list(folder.cameras).index(rows["all cameras"]["reference_camera"])

        def true_views(i):
            return [View(true_cams[c], np.zeros(5), frames[c][i]) for c in folder.cameras]

        doc["true_geometry"] = crops_psnr(ex_true, true_fit, true_views, n, truth_atlas,
                                          args.keyframe_every, ref, truth_dir)  # fmt: skip
        print(f"true geometry: {json.dumps(doc['true_geometry'])}", flush=True)
        fit = load_fit(tmp / "ds-0.work" / "fit" / "take1.npz")
        ds0 = CaptureDataset(tmp / "ds-0")
        head0, atlas0 = ds0.head()
        ex0 = TextureExtractor(head0)
        sweep = {}
        for k in [int(v) for v in args.keyframes.split(",") if v]:
            sweep[k] = crops_psnr(ex0, fit, lambda j: views_at(folder, frames, j), n, atlas0, k,
                                  ref, truth_dir)  # fmt: skip
            print(f"keyframe every {k}: {json.dumps(sweep[k])}", flush=True)
        doc["keyframes"] = sweep
        if args.picture:
            overlay(Path(args.picture), folder, head0, atlas0, fit, [n // 4, 3 * n // 4])
    doc["frames"] = n
    print(f"\nactor {args.actor}, {args.config}: {n} frames, {len(folder.cameras)} cameras at "
          f"{config.size} px, shoot {doc['shoot_s']} s")  # fmt: skip
    print("| cameras | rotation mean / max | translation | b RMSE | mouth PSNR | eyes PSNR | "
          "atlas PSNR (seen) | stage |")
    print("|---|---|---|---|---|---|---|---|")
    for label, r in rows.items():
        print(f"| {label} | {r['rot_mean_deg']:.2f}° / {r['rot_max_deg']:.2f}° | "
              f"{r['t_mean_mm']:.1f} mm | {r['b_rmse']:.3f} | {r['mouth_psnr']:.2f} dB | "
              f"{r['eyes_psnr']:.2f} dB | {r['atlas_psnr_seen']:.2f} dB | {r['stage_s']} s |")
    t = doc["true_geometry"]
    print(f"| true geometry and cameras (textures only) | | | | {t['mouth_psnr']:.2f} dB | "
          f"{t['eyes_psnr']:.2f} dB | | {t['seconds']} s |")
    if sweep:
        print("\n| keyframe every | mouth PSNR | eyes PSNR | textures |\n|---|---|---|---|")
        for k, r in sweep.items():
            print(f"| {k} | {r['mouth_psnr']:.2f} dB | {r['eyes_psnr']:.2f} dB | "
                  f"{r['seconds']} s |")
    if args.json:
        write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
