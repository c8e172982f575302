"""The ``avatar`` command line: build and inspect the offline artefacts.

Subcommands:

* ``avatar build-head --out DIR`` writes ``DIR/head/mesh.npz`` and ``DIR/textures/atlas.png``
  (the bundle layout) and prints the PCA report.
* ``avatar render-head --out docs/head`` renders the head (neutral, jaw open, smile, blink,
  turned 30 degrees) to PNGs with the headless rasterizer, so a person can look at it.
* ``avatar synth --config tiny|cpu|paper --out DIR [--pictures docs/synthetic]`` builds the
  synthetic actor's capture dataset (docs/dataset.md); with ``--actor SEED`` it shoots another
  actor as a capture folder (videos, audio, transcripts; truth apart: docs/capture.md).
* ``avatar train-face --data DIR --out RUN [--config cpu]`` trains (or resumes) the mouth and
  eye VAEs; ``avatar face-artifacts --data DIR --run RUN --out artifacts/face --docs docs/face``
  evaluates them beside baselines and writes the committed artifacts (docs/face.md).
* ``avatar train-animation --out RUN [--no-style]`` trains (or resumes) the animation model's
  three stages from ``artifacts/face/params.npz``; ``avatar animation-artifacts --run RUN
  --ablation RUN_NO_STYLE --data DIR`` evaluates it and writes ``artifacts/animation`` (weights,
  presets, style map; docs/animation.md).
* ``avatar render-pairs``, ``train-renderer``, ``renderer-info`` and ``renderer-artifacts``:
  the neural renderer (``training/cli_renderer.py``, docs/renderer.md).
* ``avatar visemes "Hello world" [--json] [--rate 1.0]`` prints the normalized text, the timed
  phonemes of the duration model and the viseme of each 25 fps frame (docs/text.md).
* ``avatar tts "Hello" -o hello.wav --timings hello.json [--voice en-us --rate 1.0 --pitch 50]``
  speaks with espeak-ng and writes a 16-bit mono WAV and the phoneme timings as JSON, in the
  ``[{"phoneme", "start_s", "end_s"}]`` format ``parse_phoneme_list`` reads.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from avatar_runtime.errors import AvatarError

#: The pictures ``render-head`` makes: name -> (expression weights, yaw in degrees, eyes closed).
HEAD_SHOTS: dict[str, tuple[dict[str, float], float, bool]] = {
    "neutral": ({}, 0.0, False),
    "jaw_open": ({"jaw_open": 1.0}, 0.0, False),
    "smile": ({"smile_l": 1.0, "smile_r": 1.0}, 0.0, False),
    "blink": ({"blink_l": 1.0, "blink_r": 1.0}, 0.0, True),
    "turn30": ({}, 30.0, False),
}


def _print_report(head, report) -> None:
    print(f"head: {head.n_vertices} vertices, {head.n_faces} triangles, "
          f"{len(head.expression_names)} expressions -> 6 PCA blendshapes")
    print(f"PCA-6 energy kept {report.energy:.4f}, relative error {report.rel_error:.4f}")
    worst = sorted(report.max_vertex_error_mm.items(), key=lambda kv: -kv[1])
    print("max vertex error (mm): " + ", ".join(f"{k} {v:.1f}" for k, v in worst))
    for name, rect in (("mouth", head.mouth_rect), ("eyes", head.eyes_rect)):
        x, y, w, h = rect.pixels(*head.atlas_size)
        print(f"{name} rect: uv {rect.as_tuple()} = {w}x{h} px at ({x}, {y})")


def _build_head(args: argparse.Namespace) -> int:
    from training.head.build import write_head

    mesh_path, atlas_path, report = write_head(args.out)
    from avatar_runtime.render.head import HeadModel

    _print_report(HeadModel.load_npz(mesh_path), report)
    print(f"wrote {mesh_path} and {atlas_path}")
    return 0


def _render_head(args: argparse.Namespace) -> int:
    from PIL import Image

    from avatar_runtime.render.raster import RasterThread
    from training.head.atlas import paint_atlas
    from training.head.build import build_head, default_camera

    head, atlas, report = build_head()
    _print_report(head, report)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    x, y, w, h = head.eyes_rect.pixels(*head.atlas_size)
    closed_eyes = paint_atlas(head.atlas_size[0], eye_closure=1.0)[y : y + h, x : x + w]
    names = list(head.expression_names)
    frames = []
    with RasterThread(head, atlas, default_camera(args.size), (args.size, args.size)) as gl:
        print(f"GL renderer: {gl.renderer}")
        for shot, (weights, yaw_deg, eyes_closed) in HEAD_SHOTS.items():
            wv = np.zeros(len(names), dtype=np.float32)
            for k, v in weights.items():
                wv[names.index(k)] = v
            pose = np.array([0.0, np.radians(yaw_deg), 0.0, 0.0, 0.0, 0.0])
            eyes = closed_eyes if eyes_closed else None
            frame = gl.render(head.expression_to_b(wv), pose, eyes=eyes).rgba[0]
            Image.fromarray(frame, "RGBA").save(out / f"{shot}.png", optimize=True)
            frames.append(frame)
    sheet = Image.new("RGBA", (args.size * len(frames), args.size), (236, 236, 232, 255))
    for i, frame in enumerate(frames):
        sheet.alpha_composite(Image.fromarray(frame, "RGBA"), (i * args.size, 0))
    sheet.convert("RGB").save(out / "sheet.png", optimize=True)
    Image.fromarray(atlas, "RGBA").resize((512, 512), Image.LANCZOS).save(out / "atlas.png")
    print(f"wrote {len(frames)} renders, sheet.png and atlas.png to {out}")
    return 0


def _rate_type(low: float, high: float):
    def parse(value: str) -> float:
        rate = float(value)
        if not (math.isfinite(rate) and low <= rate <= high):
            raise argparse.ArgumentTypeError(f"must be a number in [{low}, {high}]")
        return rate

    parse.__name__ = "rate"
    return parse


def _visemes(args: argparse.Namespace) -> int:
    from avatar_runtime.text.frontend import TextFrontend
    from avatar_runtime.text.visemes import VISEMES

    result = TextFrontend().run(args.text, rate=args.rate)
    if args.json:
        doc = {
            "text": result.normalized,
            "fps": result.fps,
            "duration_s": result.duration_s,
            "phonemes": [
                {"phoneme": p.phoneme, "start_s": round(p.start_s, 6), "end_s": round(p.end_s, 6)}
                for p in result.phonemes
            ],
            "visemes": result.visemes.tolist(),
            "viseme_names": [VISEMES[v] for v in result.visemes],
        }
        print(json.dumps(doc, ensure_ascii=False, indent=1))
        return 0
    print(f"text: {result.normalized}")
    for w in result.words:
        print(f"  {w.word}: {' '.join(w.arpabet)}  /{' '.join(w.ipa)}/  ({w.source})")
    print(f"phonemes ({len(result.phonemes)}, {result.speech_s:.3f} s):")
    for p in result.phonemes:
        print(f"  {p.phoneme:4s} {p.start_s:7.3f} {p.end_s:7.3f}")
    print(f"visemes ({len(result.visemes)} frames at {result.fps} fps, {result.duration_s:.2f} s):")
    names = [VISEMES[v] for v in result.visemes]
    for start in range(0, len(names), 25):
        print(f"  {start:5d}  {' '.join(f'{n:3s}' for n in names[start : start + 25])}".rstrip())
    return 0


def _tts(args: argparse.Namespace) -> int:
    from avatar_runtime.audio.tts import EspeakTTS, write_wav

    try:
        speech = EspeakTTS().synthesize(
            args.text, voice=args.voice, rate=args.rate, pitch=args.pitch
        )
    except ValueError as exc:  # a malformed voice name
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_wav(args.out, speech)
    print(f"wrote {args.out}: {speech.duration_s:.3f} s at {speech.sample_rate_hz} Hz, "
          f"{len(speech.phonemes)} phonemes")
    if args.timings:
        items = [{"phoneme": p.phoneme, "start_s": p.start_s, "end_s": p.end_s}
                 for p in speech.phonemes]
        Path(args.timings).write_text(json.dumps(items, ensure_ascii=False, indent=1) + "\n")
        print(f"wrote {args.timings}")
    return 0


def _synth(args: argparse.Namespace) -> int:
    from training.data.build import build_dataset, dataset_bytes, get_config

    overrides = {} if args.seed is None else {"seed": args.seed}
    config = get_config(args.config, **overrides)
    if args.actor is not None:
        return _synth_capture(args, config)
    if args.truth or args.speech_takes or args.append:
        raise AvatarError("--truth, --speech-takes and --append go with --actor (a capture "
                          "folder)")
    manifest = build_dataset(config, args.out, progress=not args.no_progress)
    frames = sum(t["n_frames"] for t in manifest["takes"])
    print(f"dataset {config.name!r}: {len(manifest['takes'])} takes, {frames} frames, "
          f"{len(manifest['cameras'])} cameras at {config.size} px, "
          f"{dataset_bytes(args.out) / 1e6:.1f} MB, built in {manifest['build_seconds']} s")
    if args.pictures:
        from training.evaluate.synth_pictures import contact_sheet, style_timeline

        out = Path(args.pictures)
        print(f"wrote {contact_sheet(args.out, out / 'contact_sheet.jpg')} and "
              f"{style_timeline(args.out, out / 'style_timeline.png')}")
    return 0


def _synth_capture(args: argparse.Namespace, config) -> int:
    from training.capture.synth import synth_capture, synth_speech

    actor = None if args.actor == "default" else args.actor
    if actor is not None and (not actor.isdigit()):
        raise AvatarError(f"--actor is a seed >= 0 or 'default', not {args.actor}")
    actor = None if actor is None else int(actor)
    if args.pictures:
        raise AvatarError("--pictures is for the dataset; a capture folder's frames are videos")
    if args.speech_takes < 0 or args.speech_frames < 25:
        raise AvatarError(f"--speech-takes must be >= 0 and --speech-frames >= 25 (one second), "
                          f"got {args.speech_takes} and {args.speech_frames}")
    if args.append and not args.speech_takes:
        raise AvatarError("--append adds speech takes: give --speech-takes N")
    try:
        if not args.append:
            summary = synth_capture(config, actor, args.out, truth=args.truth,
                                    progress=not args.no_progress)  # fmt: skip
            frames = sum(t["n_frames"] for t in summary["takes"])
            ident = summary["identity"]["names"]
            who = ("the default actor" if actor is None else
                   f"actor {actor} ({ident['skin']}, {ident['iris']} eyes, {ident['hair']} hair)")
            print(f"capture of {who}: {len(summary['takes'])} takes, {frames} frames, in "
                  f"{summary['build_seconds']} s -> {summary['capture']} "
                  f"(truth: {summary['truth']})")  # fmt: skip
        if args.speech_takes:
            takes = (args.speech_frames,) * args.speech_takes
            speech = synth_speech(config, actor, args.out, takes,
                                  tuple(args.speech_camera or ("cam1",)), truth=args.truth,
                                  progress=not args.no_progress)  # fmt: skip
            print(f"{args.speech_takes} speech takes of {args.speech_frames} frames from "
                  f"{', '.join(speech['cameras'])}, in {speech['build_seconds']} s -> "
                  f"{speech['capture']}/speech")  # fmt: skip
    except (FileExistsError, FileNotFoundError, ValueError) as exc:
        raise AvatarError(str(exc)) from None
    return 0


def _face_head(data: str, head_path: str | None):
    """The head whose blendshapes the dataset's b weigh: ``--head``, else the dataset's own
    (``CaptureDataset.head``: a captured actor's, or the procedural head of ``avatar synth``)."""
    from avatar_runtime.render.head import HeadModel
    from training.data.dataset import CaptureDataset, DatasetError

    if head_path:
        return HeadModel.load_npz(head_path)
    try:
        return CaptureDataset(data).head()[0]
    except DatasetError as exc:
        raise AvatarError(f"{exc}: pass --head mesh.npz, the head its blendshape weights b "
                          "belong to") from None


def _train_face(args: argparse.Namespace) -> int:
    from training.configs import face_preset
    from training.models.face_vae import REGIONS
    from training.train_face import train_face

    overrides = {} if args.steps is None else {"steps": args.steps}
    config = face_preset(args.config, **overrides)
    regions = REGIONS if args.region == "both" else (args.region,)
    try:
        results = train_face(args.data, args.out, config, head=_face_head(args.data, args.head),
                             regions=regions, fresh=args.fresh, progress=not args.no_progress)
    except ValueError as exc:
        raise AvatarError(str(exc)) from exc
    for region, m in results.items():
        print(f"{region}: validation L1 {m['l1']:.4f}, b RMSE {m['b_rmse']:.4f} "
              f"(working size; checkpoint in {Path(args.out) / region})")
    return 0


def _face_artifacts(args: argparse.Namespace) -> int:
    from training.face_artifacts import write_face_artifacts
    from training.models.face_vae import REGIONS

    try:
        summary = write_face_artifacts(args.data, args.run, args.out, docs=args.docs)
    except ValueError as exc:
        raise AvatarError(str(exc)) from exc
    print((Path(args.out) / "scores.md").read_text())
    for region in REGIONS:
        r = summary["regions"][region]
        print(f"{region}: {r['params'] / 1e6:.2f} M params, decoder {r['decoder_gflop']:.3f} GFLOP,"
              f" trained {r['step']} steps in {r['train_s']:.0f} s; weights {r['weights_dtype']} "
              f"(fp16 max abs texture error {r['fp16_max_abs_error'] * 255:.3f} / 255)")
    print(f"wrote {args.out}" + (f" and pictures in {args.docs}" if args.docs else ""))
    return 0


def _train_animation(args: argparse.Namespace) -> int:
    from training.configs import animation_preset
    from training.face_params import load_params
    from training.train_animation import train_animation

    overrides = {k: v for k, v in (("prior_steps", args.prior_steps),
                                   ("anim_steps", args.anim_steps)) if v is not None}
    if args.no_style:
        overrides["use_style"] = False
    try:
        params = load_params(args.params)
        if args.extra:
            from training.face_params import merge_params

            params = merge_params(params, load_params(args.extra))
        train_animation(params, args.out, animation_preset(args.config, **overrides),
                        fresh=args.fresh, progress=not args.no_progress)
    except (ValueError, OSError) as exc:
        raise AvatarError(str(exc)) from exc
    print(f"animation model trained; checkpoints and loss curves in {args.out}")
    return 0


def _perform(args: argparse.Namespace) -> int:
    from training.performances import write_performances

    if args.takes < 1 or args.frames < 25:
        raise AvatarError(f"perform needs --takes >= 1 and --frames >= 25 (one second), got "
                          f"{args.takes} and {args.frames}")
    try:
        path = write_performances(args.out, args.face, (args.frames,) * args.takes, args.seed,
                                  progress=not args.no_progress)
    except (ValueError, OSError) as exc:
        raise AvatarError(str(exc)) from exc
    print(f"wrote {args.takes} takes of {args.frames} frames to {path}")
    return 0


def _animation_artifacts(args: argparse.Namespace) -> int:
    from training.animation_artifacts import write_animation_artifacts
    from training.evaluate.animation_eval import format_table

    try:
        result = write_animation_artifacts(args.run, args.ablation, args.data, args.out,
                                           docs=args.docs, face=args.face, extra=args.extra)
    except (ValueError, OSError) as exc:
        raise AvatarError(str(exc)) from exc
    print(format_table(result))
    print(f"wrote {args.out}" + (f" and pictures in {args.docs}" if args.docs else ""))
    return 0


def _strengthen_presets(args: argparse.Namespace) -> int:
    import json

    from training.animation_infer import load_animation_models
    from training.face_params import load_params
    from training.style_presets import apply_strength, script_visemes

    path = Path(args.animation) / "presets.json"
    try:
        presets = json.loads(path.read_text())
        models, _ = load_animation_models(args.animation)
        visemes = script_visemes(load_params(Path(args.face) / "params.npz"))
        out = apply_strength(models, presets, visemes)
    except (ValueError, OSError, KeyError) as exc:
        raise AvatarError(f"{path}: {exc}") from exc
    path.write_text(json.dumps(out, indent=2) + "\n")
    for name, p in out.items():
        print(f"{name}: x{p['gain']:g}  {p['description']}")
    print(f"wrote {path}; 'avatar export' puts them in the bundle")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """An argument parser with the offline commands only (``avatar`` itself is
    ``avatar_runtime.cli``, which adds these through ``register``)."""
    parser = argparse.ArgumentParser(prog="avatar", description=__doc__.splitlines()[0])
    register(parser.add_subparsers(dest="command", required=True))
    return parser


def register(sub) -> None:
    """Add the offline commands to the ``avatar`` subparsers ``sub`` (an ``avatar.commands``
    entry point)."""
    p = sub.add_parser("build-head", help="write the procedural head files (npz + png)")
    p.add_argument("--out", required=True, help="bundle directory to write head/ and textures/ in")
    p.set_defaults(func=_build_head)
    p = sub.add_parser("render-head", help="render PNGs of the head for people to look at")
    p.add_argument("--out", default="docs/head", help="output directory (default docs/head)")
    p.add_argument("--size", type=int, default=512, help="image width and height in pixels")
    p.set_defaults(func=_render_head)
    p = sub.add_parser("visemes", help="text -> timed phonemes and a viseme per 25 fps frame")
    p.add_argument("text", help="the text to read")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--rate", type=_rate_type(0.25, 4.0), default=1.0,
                   help="speaking-rate factor, 0.25-4 (default 1.0)")
    p.set_defaults(func=_visemes)
    p = sub.add_parser("tts", help="speak text with espeak-ng: WAV + phoneme timings JSON")
    p.add_argument("text", help="the text to speak")
    p.add_argument("-o", "--out", required=True, help="WAV file to write (16-bit mono)")
    p.add_argument("--timings", help="JSON file for the phoneme timings (parse_phoneme_list)")
    p.add_argument("--voice", default="en-us", help="espeak-ng voice (default en-us)")
    p.add_argument("--rate", type=_rate_type(0.5, 2.5), default=1.0,
                   help="speaking-rate factor, 0.5-2.5; 1.0 = 175 words/min (default 1.0)")
    p.add_argument("--pitch", type=int, choices=range(0, 101), default=50, metavar="0-100",
                   help="base pitch (default 50)")
    p.set_defaults(func=_tts)
    p = sub.add_parser("synth", help="build the synthetic actor's multi-view capture dataset")
    p.add_argument("--config", default="tiny", help="preset: tiny, cpu or paper (default tiny)")
    p.add_argument("--out", required=True, help="new dataset directory")
    p.add_argument("--seed", type=int, help="override the preset's seed")
    p.add_argument("--pictures", help="also write contact_sheet.jpg and style_timeline.png here")
    p.add_argument("--actor", metavar="SEED|default",
                   help="an actor shot as a capture folder (videos, audio, transcripts: "
                        "docs/capture.md) instead of a dataset: one drawn from SEED, or the "
                        "default actor (what avatars/default is built from)")
    p.add_argument("--truth", help="with --actor: where its truth goes (default OUT.truth)")
    p.add_argument("--speech-takes", type=int, default=0, metavar="N",
                   help="with --actor: also N speech takes (more speech for the animation "
                        "model, filmed by --speech-camera alone; default 0)")
    p.add_argument("--speech-frames", type=int, default=1600,
                   help="frames per speech take (default 1600)")
    p.add_argument("--speech-camera", action="append", metavar="CAM",
                   help="a camera that films the speech takes (repeatable; default cam1, the "
                        "front)")
    p.add_argument("--append", action="store_true",
                   help="with --speech-takes: add them to the existing capture OUT")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_synth)
    p = sub.add_parser("train-face", help="train the mouth and eye VAEs (resumes a run)")
    p.add_argument("--data", required=True, help="capture dataset directory")
    p.add_argument("--out", required=True, help="run directory (one folder per region)")
    p.add_argument("--config", default="cpu", choices=("tiny", "cpu", "paper"),
                   help="preset (default cpu; training/configs.py)")
    p.add_argument("--steps", type=int, help="override the preset's steps per region")
    p.add_argument("--region", choices=("mouth", "eyes", "both"), default="both")
    p.add_argument("--head", help="mesh.npz of the head (default: the synthetic actor's)")
    p.add_argument("--fresh", action="store_true", help="discard the run's checkpoints first")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train_face)
    p = sub.add_parser("face-artifacts",
                       help="evaluate a face run; write weights, 518-d params and pictures")
    p.add_argument("--data", required=True, help="the capture dataset the run trained on")
    p.add_argument("--run", required=True, help="the train-face run directory")
    p.add_argument("--out", default="artifacts/face", help="artifact folder (artifacts/face)")
    p.add_argument("--docs", help="also write the reconstruction picture and loss curves here")
    p.set_defaults(func=_face_artifacts)
    p = sub.add_parser("train-animation",
                       help="train the priors, style encoder, animation net and 2D style VAE")
    p.add_argument("--params", default="artifacts/face/params.npz",
                   help="the face model's per-frame parameters (artifacts/face/params.npz)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--config", default="cpu", choices=("tiny", "cpu", "paper"),
                   help="preset (default cpu; training/configs.py)")
    p.add_argument("--prior-steps", type=int, help="override the preset's prior steps")
    p.add_argument("--anim-steps", type=int, help="override the preset's animation steps")
    p.add_argument("--extra", help="more training takes: an 'avatar perform' file")
    p.add_argument("--no-style", action="store_true",
                   help="the ablation without the style encoder (z_style = 0)")
    p.add_argument("--fresh", action="store_true", help="discard the run's checkpoints first")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train_animation)
    p = sub.add_parser("perform", help="more synthetic performances, encoded by the face model, "
                       "as extra animation training takes")
    p.add_argument("--face", default="artifacts/face", help="face artifacts (artifacts/face)")
    p.add_argument("--takes", type=int, default=16, help="takes (default 16)")
    p.add_argument("--frames", type=int, default=1600, help="frames per take (default 1600)")
    p.add_argument("--seed", type=int, default=2027, help="seed (default 2027; the cpu "
                   "dataset's is 2026)")
    p.add_argument("--out", required=True, help="the .npz to write")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_perform)
    p = sub.add_parser("animation-artifacts",
                       help="evaluate animation runs; write weights, presets and the style map")
    p.add_argument("--run", required=True, help="the train-animation run directory")
    p.add_argument("--ablation", required=True,
                   help="the no-style run (train-animation --no-style, from the run's priors)")
    p.add_argument("--data", required=True,
                   help="the capture dataset (its style labels, read by evaluation only)")
    p.add_argument("--face", default="artifacts/face", help="face artifacts (artifacts/face)")
    p.add_argument("--extra", help="the 'avatar perform' file the runs trained on, if any")
    p.add_argument("--out", default="artifacts/animation",
                   help="artifact folder (artifacts/animation)")
    p.add_argument("--docs", help="also write the style map, 2D plot and loss curves here")
    p.set_defaults(func=_animation_artifacts)
    p = sub.add_parser("strengthen-presets",
                       help="push each preset from neutral until the net shows it "
                            "(cycle-consistent gains; idempotent)")
    p.add_argument("--animation", default="artifacts/animation",
                   help="the animation artifact folder whose presets.json to rewrite")
    p.add_argument("--face", default="artifacts/face",
                   help="face artifacts (the training script's visemes)")
    p.set_defaults(func=_strengthen_presets)
    from training.cli_renderer import add_renderer_commands

    add_renderer_commands(sub)


def main(argv: list[str] | None = None) -> int:
    """The offline commands alone (``avatar`` is ``avatar_runtime.cli.main``); exit status."""
    from avatar_runtime.cli import run_command

    return run_command(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
