"""The prepared GPU check (issue 19): what one NVIDIA GPU does for the ``paper`` profile.

Measured on the device through torch, with warm-up and ``torch.cuda.synchronize()`` around
every timed call (medians of wall time, so Python launch overhead is included):

* ``renderer``: the paper-profile neural renderer (``NeuralRenderer``, the ``paper`` preset of
  ``RENDERER_PRESETS``: 5 levels, 64 filters, factor 4) at 512x512 with untrained weights (the
  timing does not depend on the weight values), as the exported graph runs it
  (``rgba(model(i_orig))``); fp32 (cuDNN may use TF32, torch's default for convolutions), fp16
  and bf16 autocast; NCHW and channels_last; batch 1 and batched.
* ``decoders``: both face decoders (``FaceVAE.decode_full``, mouth + eyes per frame) with the
  default avatar's configuration and texture sizes (read from ``avatars/default/manifest.json``),
  and the ``paper`` face preset beside them.
* ``raster``: the runtime's rasterizer (``RasterThread.from_bundle`` on the default bundle, as the
  Engine does), render + readback per frame, and the GL renderer string (NVIDIA, or llvmpipe:
  not the GPU).
* ``transfer``: the host <-> device copies one frame needs when the GPU runs the models but the
  raster and the encoder live on the host (pageable memory, as numpy I/O has).

From these it derives streams per GPU at 25 fps (renderer alone; decoders + renderer + raster +
copies, as a serial sum). The onnxruntime CUDA execution provider, which the server's ``paper``
profile would run, stays unmeasured: onnxruntime-gpu (~250 MB) cannot travel to that machine.

Each section runs in its own child process with its own time limit, and writes its figures as
it goes, so a hang or crash in one (an EGL driver, a CUDA error) keeps the figures of the others
and the ones it had already taken. ``--device cpu --quick`` exercises everything here without a
GPU. Run it through ``scripts/gpu_check.sh``, whose header says how to prepare and carry wheels.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import asdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run directly, not only through gpu_check.sh
    sys.path.insert(0, str(ROOT))

FPS = 25
SECTIONS = ("machine", "renderer", "decoders", "raster", "transfer")
#: Per-section limits in seconds (full run); the total budget caps them further.
LIMITS_S = {"machine": 60, "renderer": 180, "decoders": 90, "raster": 120, "transfer": 45}
#: What the raster needs beyond the GPU image, import name -> pip name, in groups installed
#: together: the GL binding, and pydantic (the image lacks it; avatar_runtime's bundle loader
#: imports it, and face_vae.py imports avatar_runtime). The second item of each pair goes along
#: whenever the group is installed: pydantic-core needs a newer typing-extensions (Sentinel) than
#: an image may have, and a newer one serves everything the older did.
WHEEL_GROUPS = (
    ({"moderngl": "moderngl", "glcontext": "glcontext"}, ()),
    ({"pydantic": "pydantic", "pydantic_core": "pydantic-core",
      "annotated_types": "annotated-types", "typing_inspection": "typing-inspection"},
     ("typing-extensions",)),
)
ORT_CUDA_NOTE = (
    "the onnxruntime CUDA execution provider path (what the server's `paper` profile runs) is "
    "unmeasured: onnxruntime-gpu (~250 MB) cannot travel to the GPU machine (64 MiB limit), which "
    "has only the CPU onnxruntime; these figures are torch on CUDA"
)


# --- arguments ---------------------------------------------------------------------------------


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", choices=("cuda", "cpu"), default="cuda")
    p.add_argument("--quick", action="store_true",
                   help="tiny iteration counts, 256x256, batch 1 and 2 (to exercise the script)")
    p.add_argument("--size", type=int, help="renderer and raster frame size (512; quick 256)")
    p.add_argument("--batches", help="comma list (1,4,8; quick 1,2)")
    p.add_argument("--precisions", help="comma list of fp32,fp16,bf16 (cuda: all three; cpu: fp32)")
    p.add_argument("--iters", type=int, help="timed calls per configuration (30; quick 3)")
    p.add_argument("--warmup", type=int, help="untimed calls first (10; quick 1)")
    p.add_argument("--threads", type=int,
                   help="torch CPU threads (cpu: 1: with 2 on a busy 2-core machine the tiny "
                   "U-Net took 28x longer; cuda: torch's default)")
    p.add_argument("--renderer-preset", default="paper", choices=("paper", "cpu", "tiny"),
                   help="RENDERER_PRESETS entry (paper is the point; tiny keeps tests fast)")
    p.add_argument("--bundle", default=str(ROOT / "avatars" / "default"))
    p.add_argument("--wheels", help="folder of cp312 wheels (moderngl, glcontext, pydantic...)")
    p.add_argument("--json", help="output path ($OUT/gpu_check.json, else runs/gpu_check.json)")
    p.add_argument("--budget-s", type=float, default=420.0, help="total wall-clock budget")
    p.add_argument("--section", choices=SECTIONS, help=argparse.SUPPRESS)
    p.add_argument("--section-out", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    q = args.quick
    args.size = args.size or (256 if q else 512)
    args.batches = [int(b) for b in (args.batches or ("1,2" if q else "1,4,8")).split(",")]
    default_prec = "fp32,fp16,bf16" if args.device == "cuda" else "fp32"
    args.precisions = (args.precisions or default_prec).split(",")
    if bad := set(args.precisions) - {"fp32", "fp16", "bf16"}:
        p.error(f"unknown precisions {sorted(bad)}")
    if args.threads is None:
        args.threads = 1 if args.device == "cpu" else 0
    args.iters = args.iters or (3 if q else 30)
    args.warmup = args.warmup if args.warmup is not None else (1 if q else 10)
    return args


# --- helpers for the sections (children) -------------------------------------------------------


class Recorder:
    """A section's figures, rewritten to its file after every change (a timeout keeps them)."""

    def __init__(self, path: str) -> None:
        self.path = Path(path)
        self.data: dict[str, Any] = {"status": "running", "results": []}
        self.flush()

    def set(self, **fields: Any) -> None:
        self.data.update(fields)
        self.flush()

    def add(self, result: dict[str, Any], line: str) -> None:
        self.data["results"].append(result)
        self.flush()
        print(f"  {line}", flush=True)

    def flush(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.data, indent=1))
        os.replace(tmp, self.path)


def _torch(device: str, threads: int):
    """(torch, device, sync) with cuDNN autotuning on (the server would run fixed shapes)."""
    import torch

    if threads:
        torch.set_num_threads(threads)
    if device == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError("torch sees no CUDA device")
        torch.backends.cudnn.benchmark = True
        return torch, torch.device("cuda"), torch.cuda.synchronize
    return torch, torch.device("cpu"), lambda: None


def _time_ms(fn, sync, warmup: int, iters: int) -> list[float]:
    """Wall time of ``iters`` calls in ms, each synchronized, after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def _figures(times: list[float], batch: int) -> dict[str, float]:
    ms = statistics.median(times)
    return {"ms_call": round(ms, 3), "ms_call_min": round(min(times), 3),
            "ms_frame": round(ms / batch, 3), "fps": round(1e3 * batch / ms, 1)}


def _record(rec: Recorder, key: dict[str, Any], label: str, *,
            times: list[float] | None = None, error: BaseException | None = None) -> None:
    """One configuration's figures (``key["batch"]`` frames per call), or why it failed."""
    if error is not None:
        rec.add({**key, "error": f"{type(error).__name__}: {error}"},
                f"{label}: {type(error).__name__}: {error}")
        return
    fig = _figures(times or [], key["batch"])
    rec.add({**key, **fig}, f"{label}: {fig['ms_call']} ms/call, {fig['ms_frame']} ms/frame")


def _autocast(torch, device, precision: str):
    dtype = {"fp16": torch.float16, "bf16": torch.bfloat16}.get(precision)
    return torch.autocast(device.type, dtype=dtype, enabled=dtype is not None)


def _manifest(bundle: str) -> dict[str, Any]:
    """The bundle's manifest as plain JSON (no pydantic needed)."""
    return json.loads((Path(bundle) / "manifest.json").read_text())


def _tex_shapes(manifest: dict[str, Any]) -> dict[str, tuple[int, int]]:
    """Region -> (h, w) of its decoded texture, from the decoders' output specs."""
    comps = manifest["components"]
    return {r: tuple(comps[f"face_{r}_decoder"]["outputs"][f"tex_{r}"]["shape"][1:3])
            for r in ("mouth", "eyes")}


# --- sections ----------------------------------------------------------------------------------


def section_machine(args: argparse.Namespace, rec: Recorder) -> None:
    from importlib.metadata import PackageNotFoundError, version

    info: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform(),
                            "cpu": _cpu_model(), "cores": os.cpu_count()}
    for dist in ("torch", "onnx", "onnxruntime", "onnxruntime-gpu", "moderngl", "pydantic",
                 "numpy"):
        try:
            info[f"{dist}_version"] = version(dist)
        except PackageNotFoundError:
            info[f"{dist}_version"] = None
    try:
        import onnxruntime as ort

        info["ort_providers"] = ort.get_available_providers()
    except Exception as exc:  # noqa: BLE001 - reported, not fatal
        info["ort_providers"] = f"unavailable: {type(exc).__name__}: {exc}"
    import torch

    info["torch_cuda_build"] = torch.version.cuda
    info["cuda_available"] = torch.cuda.is_available()
    if torch.cuda.is_available():
        props = torch.cuda.get_device_properties(0)
        info.update(gpu=torch.cuda.get_device_name(0), gpu_memory_gib=round(props.total_memory
                    / 2**30, 1), gpu_capability=f"{props.major}.{props.minor}",
                    cudnn_version=torch.backends.cudnn.version(), driver=_driver_version())
    rec.set(**info)
    print(f"  {info.get('gpu', 'no GPU')} | driver {info.get('driver')} | CUDA (torch build) "
          f"{info['torch_cuda_build']} | {info['cpu']} x{info['cores']} | python "
          f"{info['python']} | torch {info['torch_version']}", flush=True)


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _driver_version() -> str | None:
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=20, check=True).stdout
        return out.strip().splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError):
        try:  # the kernel module's own line
            return Path("/proc/driver/nvidia/version").read_text().splitlines()[0]
        except (OSError, IndexError):
            return None


def section_renderer(args: argparse.Namespace, rec: Recorder) -> None:
    torch, dev, sync = _torch(args.device, args.threads)
    from training.configs import RENDERER_PRESETS
    from training.models.renderer_unet import NeuralRenderer, parameter_count, renderer_flops, rgba

    net = RENDERER_PRESETS[args.renderer_preset].net
    torch.manual_seed(0)
    model = NeuralRenderer(**asdict(net)).eval()
    rec.set(preset=args.renderer_preset, levels=net.levels, filters=net.filters,
            factor=net.factor, size=args.size, params=parameter_count(model),
            gflop_per_frame=round(renderer_flops(model, args.size) / 1e9, 2),
            weights="untrained (random init); the timing does not depend on the weight values")
    print(f"  {args.renderer_preset} U-Net: {rec.data['params'] / 1e6:.1f} M params, "
          f"{rec.data['gflop_per_frame']} GFLOP per {args.size}^2 frame", flush=True)
    model.to(dev)
    layouts = ("nchw", "nhwc") if dev.type == "cuda" else ("nchw",)
    for layout in layouts:
        fmt = torch.channels_last if layout == "nhwc" else torch.contiguous_format
        model.to(memory_format=fmt)
        for precision in args.precisions:
            for batch in args.batches:
                key = {"precision": precision, "layout": layout, "batch": batch}
                try:
                    x = torch.rand(batch, 4, args.size, args.size, device=dev)
                    x[:, 3] = (x[:, 3] > 0.3).float()  # the raster's binary mask
                    x = x.contiguous(memory_format=fmt)
                    with torch.inference_mode(), _autocast(torch, dev, precision):
                        times = _time_ms(lambda x=x: rgba(model(x)), sync, args.warmup, args.iters)
                    _record(rec, key, f"{precision} {layout} b{batch}", times=times)
                except Exception as exc:  # noqa: BLE001 - one configuration, keep the others
                    _record(rec, key, f"{precision} {layout} b{batch}", error=exc)
                    if dev.type == "cuda":
                        torch.cuda.empty_cache()


def section_decoders(args: argparse.Namespace, rec: Recorder) -> None:
    torch, dev, sync = _torch(args.device, args.threads)
    from training.configs import FACE_PRESETS, face_config_from_dict

    try:
        from training.models.face_vae import FaceVAE
    except ImportError as exc:  # face_vae imports avatar_runtime (pydantic, onnxruntime)
        rec.set(status="not measured", error=f"decoders not measured: missing {exc.name} "
                "(training.models.face_vae imports avatar_runtime; carry its wheels, --wheels)")
        return
    manifest = _manifest(args.bundle)
    shapes = _tex_shapes(manifest)
    face = manifest.get("provenance", {}).get("training", {}).get("face", {})
    # The default avatar's own training config; without one, the cpu preset it was trained from.
    configs = {"default avatar": {
        r: face_config_from_dict(face[r]).model if r in face else FACE_PRESETS["cpu"].model
        for r in ("mouth", "eyes")}}
    if not args.quick:
        configs["paper preset"] = {r: FACE_PRESETS["paper"].model for r in ("mouth", "eyes")}
    rec.set(tex_shapes={r: list(s) for r, s in shapes.items()},
            weights="untrained (random init); the timing does not depend on the weight values",
            configs={name: {r: asdict(c) for r, c in pair.items()} for name, pair in
                     configs.items()})
    for name, pair in configs.items():
        torch.manual_seed(0)
        # b_owned only masks the b output; all-True costs the same as the real split.
        vaes = {r: FaceVAE(pair[r], shapes[r], (True,) * 6).eval().to(dev) for r in pair}
        gflop = sum(v.decoder_flops() for v in vaes.values()) / 1e9
        print(f"  {name}: both decoders {gflop:.2f} GFLOP per frame", flush=True)
        for precision in args.precisions:
            for batch in args.batches:
                key = {"config": name, "precision": precision, "batch": batch,
                       "gflop_per_frame": round(gflop, 3)}
                try:
                    z = {r: torch.randn(batch, pair[r].latent, device=dev) for r in vaes}

                    def both(z=z, vaes=vaes) -> None:
                        for r, vae in vaes.items():
                            vae.decode_full(z[r])

                    with torch.inference_mode(), _autocast(torch, dev, precision):
                        times = _time_ms(both, sync, args.warmup, args.iters)
                    _record(rec, key, f"{name} {precision} b{batch}", times=times)
                except Exception as exc:  # noqa: BLE001 - one configuration, keep the others
                    _record(rec, key, f"{name} {precision} b{batch}", error=exc)


def section_raster(args: argparse.Namespace, rec: Recorder) -> None:
    try:  # the runtime's own rasterizer; imported here so the other sections need none of it
        import numpy as np

        from avatar_runtime.bundle.loader import load_bundle
        from avatar_runtime.render.raster import RasterThread
    except ImportError as exc:
        rec.set(status="not measured", error=f"raster not measured: missing {exc.name}")
        return
    # moderngl and glcontext load only when the context is made, behind GLUnavailableError.
    if missing := [m for m in ("moderngl", "glcontext") if importlib.util.find_spec(m) is None]:
        rec.set(status="not measured", error=f"raster not measured: missing {', '.join(missing)}")
        return
    rng = np.random.default_rng(0)
    with load_bundle(args.bundle) as bundle:
        with RasterThread.from_bundle(bundle, (args.size, args.size)) as gl:
            renderer = gl.renderer
            on_gpu = "nvidia" in renderer.lower()
            rec.set(gl_renderer=renderer, gl_version=gl.rasterizer.gl_version, on_gpu=on_gpu,
                    size=args.size, egl_vendor=os.environ.get("__EGL_VENDOR_LIBRARY_FILENAMES"),
                    gl_note="NVIDIA EGL: on the GPU" if on_gpu else
                    f"not the GPU: the GL renderer is {renderer!r}")
            print(f"  GL renderer: {renderer} ({'the GPU' if on_gpu else 'NOT the GPU'})",
                  flush=True)
            n = max(args.batches)
            textures = {}
            for region in ("mouth", "eyes"):
                h, w = gl.rasterizer.texture_shape(region)
                textures[region] = rng.integers(0, 256, (n, h, w, 4), dtype=np.uint8)
            b = rng.normal(0.0, 0.5, (n, 6))
            pose = np.zeros((n, 6))
            pose[:, :3] = rng.normal(0.0, 0.1, (n, 3))
            # More calls than the models: one frame is cheap, and GL timings are noisier.
            iters = args.iters * 3
            for batch in args.batches:
                def call(batch=batch) -> None:
                    gl.render_batch(b[:batch], pose[:batch], mouth=textures["mouth"][:batch],
                                    eyes=textures["eyes"][:batch])

                fig = _figures(_time_ms(call, lambda: None, args.warmup, iters), batch)
                rec.add({"batch": batch, **fig}, f"raster + readback b{batch}: "
                        f"{fig['ms_frame']} ms/frame")


def section_transfer(args: argparse.Namespace, rec: Recorder) -> None:
    if args.device != "cuda":
        rec.set(status="skipped", note="no host <-> device copies on the CPU")
        return
    torch, dev, sync = _torch(args.device, args.threads)
    shapes = _tex_shapes(_manifest(args.bundle))
    s = args.size
    rec.set(note="per frame: raster RGBA uint8 to the device; the renderer's (4, H, W) float32 "
            "and both decoded textures (float32) back, pageable host memory")
    for batch in args.batches:
        raster = torch.randint(0, 256, (batch, s, s, 4), dtype=torch.uint8)
        out = torch.rand(batch, 4, s, s, device=dev)
        tex = [torch.rand(batch, *shapes[r], 3, device=dev) for r in ("mouth", "eyes")]

        def copies(raster=raster, out=out, tex=tex) -> None:
            raster.to(dev).permute(0, 3, 1, 2).float().div_(255.0)
            out.cpu()
            for t in tex:
                t.cpu()

        fig = _figures(_time_ms(copies, sync, args.warmup, args.iters), batch)
        rec.add({"batch": batch, **fig}, f"copies b{batch}: {fig['ms_frame']} ms/frame")


SECTION_FUNCS = {"machine": section_machine, "renderer": section_renderer,
                 "decoders": section_decoders, "raster": section_raster,
                 "transfer": section_transfer}


def run_child(args: argparse.Namespace) -> int:
    rec = Recorder(args.section_out)
    try:
        SECTION_FUNCS[args.section](args, rec)
        if rec.data["status"] == "running":
            rec.set(status="ok")
    except Exception as exc:  # noqa: BLE001 - the parent reports it and goes on
        traceback.print_exc()
        missing = f" (missing {exc.name})" if isinstance(exc, ImportError) else ""
        rec.set(status="error", error=f"{type(exc).__name__}: {exc}{missing}")
    return 0


# --- the parent: wheels, sections under limits, streams, report -------------------------------


def install_wheels(wheels: str | None, target: Path) -> dict[str, Any]:
    """Install the missing packages of ``WHEEL_GROUPS`` offline from ``wheels`` into ``target``
    (one pip call per group, so a folder without pydantic still gives the GL packages)."""
    missing = [m for group, _ in WHEEL_GROUPS for m in group if importlib.util.find_spec(m) is None]
    info: dict[str, Any] = {"missing_before": missing, "wheels": wheels, "installed": [],
                            "errors": []}
    if missing and not wheels:
        info["errors"].append(f"missing {', '.join(missing)} and no --wheels folder given")
    for group, along in WHEEL_GROUPS if missing and wheels else ():
        names = [pip_name for mod, pip_name in group.items() if mod in missing]
        if not names:
            continue
        names += along
        print(f"== installing {' '.join(names)} from {wheels} into {target}", flush=True)
        cmd = [sys.executable, "-m", "pip", "install", "--no-index", "--no-deps",
               "--no-cache-dir", "--disable-pip-version-check", "-q", "--find-links", wheels,
               "--target", str(target), *names]
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
            if done.returncode == 0:
                info["installed"] += names
                continue
            error = (done.stderr or done.stdout).strip()[-400:]
        except (OSError, subprocess.SubprocessError) as exc:
            error = f"{type(exc).__name__}: {exc}"
        info["errors"].append(f"pip install {' '.join(names)} failed: {error}")
        print(f"   {info['errors'][-1]}", flush=True)
    return info


def run_section(name: str, argv: list[str], env: dict[str, str], limit_s: float,
                tmp: Path) -> dict[str, Any]:
    """One section in a child process under ``limit_s``; whatever it wrote survives."""
    out = tmp / f"{name}.json"
    cmd = [sys.executable, str(Path(__file__).resolve()), *argv, "--section", name,
           "--section-out", str(out)]
    print(f"== {name} (limit {limit_s:.0f} s)", flush=True)
    t0 = time.monotonic()
    timed_out, rc = False, 0
    try:
        rc = subprocess.run(cmd, env=env, timeout=limit_s).returncode
    except subprocess.TimeoutExpired:
        timed_out = True
    try:
        data = json.loads(out.read_text())
    except (OSError, ValueError):
        data = {"status": "error", "results": []}
    data["wall_s"] = round(time.monotonic() - t0, 1)
    if timed_out:
        data.update(status="timeout", error=f"stopped at its {limit_s:.0f} s limit (the figures "
                    "taken before that are kept)")
    elif rc or data["status"] == "running":
        data.update(status="error", error=data.get("error") or f"the child exited with {rc}")
    if data["status"] != "ok":
        print(f"   {name}: {data['status']}: {data.get('error') or data.get('note')}", flush=True)
    return data


def _best(section: dict[str, Any], **match: Any) -> dict[str, Any] | None:
    """The lowest ms/frame among the section's good results matching ``match``, batched
    (batch > 1) where any are."""
    rows = [r for r in section.get("results", []) if "ms_frame" in r
            and all(r.get(k) == v for k, v in match.items())]
    batched = [r for r in rows if r["batch"] > 1]
    return min(batched or rows, key=lambda r: r["ms_frame"], default=None)


def streams(report: dict[str, Any], precisions: list[str]) -> dict[str, Any]:
    """Streams per GPU at 25 fps from each stage's best batched figure (a serial sum on one GPU;
    host <-> device copies are added to the full path)."""
    rows = []
    copies = _best(report["transfer"])
    paths = (("renderer", ("renderer",)), ("decoders + renderer", ("decoders", "renderer")),
             ("decoders + renderer + raster + copies", ("decoders", "renderer", "raster")))
    for p in precisions:
        parts = {"renderer": _best(report["renderer"], precision=p),
                 "decoders": _best(report["decoders"], precision=p, config="default avatar"),
                 "raster": _best(report["raster"])}
        for path, need in paths:
            row: dict[str, Any] = {"path": path, "precision": p}
            missing = [n for n in need if parts[n] is None]
            if missing:
                row.update(streams=None, missing=missing)
            else:
                ms = sum(parts[n]["ms_frame"] for n in need)
                if "raster" in need and copies:
                    ms += copies["ms_frame"]
                row.update(batch=parts["renderer"]["batch"], layout=parts["renderer"].get("layout"),
                           batches={n: parts[n]["batch"] for n in need}, ms_frame=round(ms, 3),
                           fps=round(1e3 / ms, 1), streams=round(1e3 / ms / FPS, 1))
            rows.append(row)
    return {"fps_target": FPS, "rows": rows,
            "note": "streams = frames/s the GPU does in the batched configuration / 25 fps; "
                    "stages summed as if serial on one GPU; CPU-side work (text, animation net, "
                    "encode) not counted" + ("" if copies else "; no host <-> device copies")}


def _table(report: dict[str, Any]) -> str:
    lines = ["| section | configuration | batch | ms/call | ms/frame | frames/s |",
             "|---|---|---|---|---|---|"]
    for name in ("renderer", "decoders", "raster", "transfer"):
        sec = report[name]
        for r in sec.get("results", []):
            conf = " ".join(str(r[k]) for k in ("config", "precision", "layout") if k in r) or "-"
            if "error" in r:
                lines.append(f"| {name} | {conf} | {r['batch']} | error: {r['error'][:60]} | | |")
            else:
                lines.append(f"| {name} | {conf} | {r['batch']} | {r['ms_call']} | "
                             f"{r['ms_frame']} | {r['fps']} |")
        if sec.get("status") != "ok":
            why = sec.get("error") or sec.get("note") or ""
            why = why if "not measured" in why else f"{sec.get('status')}: {why}"
            lines.append(f"| {name} | {why} | | | | |")
    lines += ["", "| streams per GPU at 25 fps | precision | batch | ms/frame | frames/s | "
              "streams |", "|---|---|---|---|---|---|"]
    for r in report["streams"]["rows"]:
        if r["streams"] is None:
            lines.append(f"| {r['path']} | {r['precision']} | | | | not measured "
                         f"(missing {', '.join(r['missing'])}) |")
        else:
            lines.append(f"| {r['path']} | {r['precision']} | {r['batch']} | {r['ms_frame']} | "
                         f"{r['fps']} | {r['streams']} |")
    return "\n".join(lines)


def _json_path(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    if os.environ.get("OUT"):
        return Path(os.environ["OUT"]) / "gpu_check.json"
    return ROOT / "runs" / "gpu_check.json"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    if args.section:
        return run_child(args)
    t_start = time.monotonic()
    report: dict[str, Any] = {
        "settings": {k: getattr(args, k) for k in ("device", "quick", "size", "batches",
                                                   "precisions", "iters", "warmup",
                                                   "threads", "renderer_preset", "bundle")},
        "ort_cuda_ep": {"measured": False, "reason": ORT_CUDA_NOTE},
    }
    with tempfile.TemporaryDirectory(prefix="gpu_check_") as tmp_name:
        tmp = Path(tmp_name)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        site = tmp / "site"
        paths = [str(ROOT), env.get("PYTHONPATH", "")]
        for name in SECTIONS:
            if name == "renderer":  # after the machine line, before anything imports them
                report["wheels"] = install_wheels(args.wheels, site)
                if report["wheels"]["installed"]:
                    paths.insert(0, str(site))
            env["PYTHONPATH"] = os.pathsep.join(p for p in paths if p)
            left = args.budget_s - (time.monotonic() - t_start) - 5.0
            if left < 10.0:
                report[name] = {"status": "skipped", "error": "the total budget is spent",
                                "results": []}
                continue
            report[name] = run_section(name, argv, env, min(LIMITS_S[name], left), tmp)
    report["streams"] = streams(report, args.precisions)
    report["wall_s"] = round(time.monotonic() - t_start, 1)

    m = report["machine"]
    print(f"\n## GPU check: {m.get('gpu', 'no GPU (' + args.device + ')')}\n")
    print(f"machine: {m.get('gpu', 'no GPU')}, driver {m.get('driver', '-')}, CUDA (torch "
          f"build) {m.get('torch_cuda_build', '-')}, {m.get('cpu', '-')} x{m.get('cores', '-')}, "
          f"python {m.get('python', '-')}, torch {m.get('torch_version', '-')}, onnxruntime "
          f"{m.get('onnxruntime_version', '-')} {m.get('ort_providers', '')}")
    r = report["renderer"]
    if r.get("params"):
        print(f"renderer: {r['preset']} U-Net ({r['levels']} levels, {r['filters']} filters, "
              f"factor {r['factor']}), {r['params'] / 1e6:.1f} M params, {r['gflop_per_frame']} "
              f"GFLOP per {r['size']}^2 frame, {r['weights']}")
    g = report["raster"]
    print(f"raster: {g.get('gl_note') or g.get('error') or g.get('status')}")
    for error in report["wheels"]["errors"]:
        print(f"wheels: {error}")
    print(f"\n{_table(report)}\n")
    print(f"{report['streams']['note']}.")
    print(f"ORT CUDA EP: {ORT_CUDA_NOTE}.")
    path = _json_path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1))
    print(f"figures written to {path} ({report['wall_s']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
