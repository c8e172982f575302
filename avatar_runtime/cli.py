"""The ``avatar`` command: the runtime's commands here, the others from installed packages.

* ``avatar render "text" [--style happy] -o out.webm|out.mp4|frames/`` renders one utterance
  offline, as fast as the machine goes: WebM (VP8/VP9) with alpha, MP4 (H.264) over a background
  colour, or a PNG sequence with alpha; ``--tts`` speaks it with espeak-ng and muxes the audio.
  ``--audio FILE [--transcript TEXT]`` animates a recording instead, with its audio muxed in.
* ``avatar align AUDIO [--transcript TEXT] [--json]`` prints the phoneme timings and the
  visemes at 25 fps the aligner finds in a recording (``avatar_runtime.speech``).
* ``avatar style-from REFERENCE [--take T] [--json]`` prints the ``z_style`` of a reference
  performance (parameters of a sidecar or a take) by the bundle's style encoder.
* ``avatar bench [--json]`` measures the pipeline on the default bundle (``bench.py``).

Commands that need more than the runtime (``avatar export``, the training commands, later
``avatar serve``) are added by the packages that own them through the ``avatar.commands``
entry points (``register(subparsers)`` each, see ``pyproject.toml``), so this module never
imports them and the serving image, which has no torch, still has a working ``avatar``.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points
from pathlib import Path

from avatar_runtime.errors import AvatarError

ENTRY_POINTS = "avatar.commands"
DEFAULT_BUNDLE = Path("avatars") / "default"
REFERENCE_UNET = Path("runs/reference/renderer_unet_paper.onnx")


def default_bundle() -> Path:
    """``avatars/default`` of the working directory, else of the checkout this package is in."""
    if DEFAULT_BUNDLE.is_dir():
        return DEFAULT_BUNDLE
    return Path(__file__).resolve().parents[1] / DEFAULT_BUNDLE


def _colour(value: str) -> tuple[int, int, int]:
    text = value.removeprefix("#")
    if len(text) != 6 or any(c not in "0123456789abcdefABCDEF" for c in text):
        raise argparse.ArgumentTypeError(f"{value!r} is not a colour like #RRGGBB")
    return (int(text[0:2], 16), int(text[2:4], 16), int(text[4:6], 16))


def _style(value: str) -> str | list[float]:
    """A preset name, or comma-separated numbers (2: a point, 128: a z_style)."""
    if "," not in value:
        return value
    try:
        numbers = [float(v) for v in value.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is neither a preset name nor numbers "
                                         "separated by commas") from None
    if len(numbers) not in (2, 128):
        raise argparse.ArgumentTypeError(f"a style takes 2 numbers (a point) or 128 (a z_style), "
                                         f"not {len(numbers)}")
    return numbers


def _render(args: argparse.Namespace) -> int:
    import time

    from avatar_runtime.session import Engine, render_to_file

    if (args.text is None) == (args.audio is None):
        raise AvatarError("give the text to say or --audio FILE, not both and not neither")
    if args.audio is not None:
        utterance = {"audio": _b64_file(args.audio), "style": args.style}
        if args.transcript:
            utterance["transcript"] = args.transcript
    else:
        utterance = {"text": args.text, "tts": args.tts, "style": args.style}
    t0 = time.perf_counter()
    with Engine(args.bundle, args.profile, allow_cpu_fallback=args.allow_cpu_fallback,
                size=args.size) as engine:
        n = render_to_file(engine, utterance, args.out, seed=args.seed, codec=args.codec,
                           background=args.background, overwrite=args.overwrite)
        seconds = time.perf_counter() - t0
    audio = " with its audio" if args.audio else " with TTS audio" if args.tts else ""
    print(f"wrote {args.out}: {n} frames ({n / engine.fps:.2f} s at {engine.fps} fps, "
          f"{engine.size[0]}x{engine.size[1]}) in {seconds:.1f} s "
          f"({n / seconds:.1f} frames/s){audio}")
    return 0


def _read(path: Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as err:
        raise AvatarError(f"cannot read {path}: {err.strerror or err}") from None


def _b64_file(path: Path) -> str:
    import base64

    return base64.b64encode(_read(path)).decode("ascii")


def _align(args: argparse.Namespace) -> int:
    import json
    import time

    from avatar_runtime.speech import Aligner, decode_audio
    from avatar_runtime.speech.decode import MAX_AUDIO_S
    from avatar_runtime.text.visemes import VISEMES

    audio = decode_audio(_read(args.audio), 16000, max_s=max(MAX_AUDIO_S, args.max_seconds))
    t0 = time.process_time()
    found = Aligner().align(audio, args.transcript, method=args.method)
    cpu = time.process_time() - t0
    visemes = found.visemes()
    if args.json:
        print(json.dumps({
            "method": found.method, "transcript": found.transcript,
            "duration_s": round(found.duration_s, 4), "fps": 25,
            "phonemes": [{"phoneme": p.phoneme, "start_s": round(p.start_s, 4),
                          "end_s": round(p.end_s, 4)} for p in found.phonemes],
            "visemes": visemes.tolist(), "cpu_s": round(cpu, 3)}))
        return 0
    print(f"{args.audio}: {found.duration_s:.2f} s, method {found.method}, "
          f"{cpu / found.duration_s:.3f} s of CPU per second of audio")
    if found.transcript:
        print(f"transcript: {found.transcript}")
    for p in found.phonemes:
        print(f"{p.start_s:8.3f} {p.end_s:8.3f}  {p.phoneme}")
    print("visemes at 25 fps: " + " ".join(VISEMES[v] for v in visemes))
    return 0


def _style_from(args: argparse.Namespace) -> int:
    import json

    from avatar_runtime.bundle import Role, load_bundle
    from avatar_runtime.session.named_styles import StyleLibrary, load_reference

    x = load_reference(args.reference, args.take)
    with load_bundle(args.bundle or default_bundle()) as bundle:
        m = bundle.manifest
        encoder = bundle.model(Role.STYLE_ENCODER) if Role.STYLE_ENCODER in m.components else None
        library = StyleLibrary(encoder, set(m.styles), m.fps)
        start = round(args.start * m.fps)
        end = None if args.seconds is None else start + round(args.seconds * m.fps)
        z = library.encode(x[start:end])
    frames = len(x[start:end])
    doc = {"name": args.name, "frames": frames, "z_style": [round(float(v), 6) for v in z]}
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"{args.name}: z_style of {frames} frames ({frames / m.fps:.1f} s) of "
              f"{args.reference}; say it with {{\"style\": {{\"z_style\": [...]}}}} "
              "(--json prints the vector), or POST the reference to "
              "/v1/avatars/{id}/styles to name it on a server")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from avatar_runtime.bench import run_bench

    return run_bench(args)


def _add_runtime_commands(sub) -> None:
    p = sub.add_parser("render", help="render one utterance to WebM/MP4 or PNGs, offline")
    p.add_argument("text", nargs="?", help="what to say (or --audio)")
    p.add_argument("--audio", type=Path, help="a recording to animate instead (WAV, FLAC, MP3, "
                   "Ogg/WebM Opus, AAC/M4A); its audio is muxed in")
    p.add_argument("--transcript", help="what --audio says, if known (better timings)")
    p.add_argument("-o", "--out", required=True,
                   help="out.webm (alpha), out.mp4 (over --background) or a folder for PNGs")
    p.add_argument("--style", type=_style,
                   help="a preset name, 'x,y' in the 2-D style space, or 128 values")
    p.add_argument("--tts", action=argparse.BooleanOptionalAction, default=True,
                   help="speak the text with espeak-ng and mux the audio (default: on)")
    p.add_argument("--bundle", type=Path, default=None, help="bundle (default avatars/default)")
    p.add_argument("--profile", default="cpu", choices=("cpu", "paper"))
    p.add_argument("--allow-cpu-fallback", action="store_true",
                   help="let the paper profile run on the CPU when CUDA is missing")
    p.add_argument("--size", type=int, help="frame size in pixels (default: the profile's)")
    p.add_argument("--codec", choices=("vp8", "vp9"), help="WebM codec (default vp8)")
    p.add_argument("--background", type=_colour, default=(255, 255, 255),
                   help="MP4 background colour #RRGGBB (default #ffffff)")
    p.add_argument("--seed", type=int, default=0, help="motion seed (default 0)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing PNG folder")
    p.set_defaults(func=_render)
    p = sub.add_parser("align", help="phoneme timings and visemes of a recording")
    p.add_argument("audio", type=Path, help="WAV, FLAC, MP3, Ogg/WebM Opus, AAC/M4A")
    p.add_argument("--transcript", help="what it says, if known (forced alignment)")
    p.add_argument("--method", choices=("auto", "sphinx", "warp", "words", "phones"),
                   help="default: auto with a transcript, words without")
    p.add_argument("--max-seconds", type=float, default=600.0, help="longest audio accepted")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_align)

    p = sub.add_parser("style-from", help="the z_style of a reference performance (the "
                       "bundle's style encoder)")
    p.add_argument("reference", type=Path, help="parameters (T, 518): .npy, a face-parameters "
                   ".npz (avatar face-artifacts) or .json (frames, or sidecar frame messages)")
    p.add_argument("--take", help="the take of a face-parameters .npz")
    p.add_argument("--start", type=float, default=0.0, help="seconds into the reference")
    p.add_argument("--seconds", type=float, help="how much of it (default: to its end)")
    p.add_argument("--name", default="example", help="the style's name in the output")
    p.add_argument("--bundle", type=Path, default=None, help="bundle (default avatars/default)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_style_from)

    p = sub.add_parser("bench", help="measure the runtime on this machine (per stage, fps, TTFF)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--bundle", type=Path, default=None, help="bundle (default avatars/default)")
    p.add_argument("--reference", type=Path, default=REFERENCE_UNET,
                   help="the paper-profile U-Net for the reference path (python -m exporters "
                        "reference-unet)")
    p.add_argument("--no-reference", action="store_true", help="skip the reference path")
    p.add_argument("--seconds", type=float, default=8.0, help="seconds of speech per fps run")
    p.add_argument("--ttff-runs", type=int, default=20, help="utterances timed for TTFF")
    p.add_argument("--markdown", type=Path, help="also write the results table to this file")
    p.add_argument("--no-capacity", action="store_true",
                   help="skip the capacity figures (streams and sessions held in real time)")
    p.add_argument("--no-baseline", action="store_true",
                   help="skip today's path (full tier, idle rendered live) beside them")
    p.set_defaults(func=_bench)


def build_parser() -> argparse.ArgumentParser:
    """The ``avatar`` parser: the runtime commands plus every installed ``avatar.commands``."""
    parser = argparse.ArgumentParser(prog="avatar", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_runtime_commands(sub)
    for ep in sorted(entry_points(group=ENTRY_POINTS), key=lambda e: e.name):
        try:
            register = ep.load()
        except ModuleNotFoundError as exc:
            # the plugin's own package is not installed (the server image has no training or
            # exporters): its commands are simply absent; any other missing module is an error
            if exc.name == ep.module.split(".")[0]:
                continue
            raise
        register(sub)
    return parser


def run_command(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen command; an ``AvatarError`` is one line on stderr and
    exit status 1, never a traceback."""
    args = parser.parse_args(argv)
    if getattr(args, "bundle", "absent") is None:
        args.bundle = default_bundle()
    try:
        return int(args.func(args))
    except AvatarError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``avatar``; returns the exit status."""
    return run_command(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
