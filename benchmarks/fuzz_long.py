"""Hypothesis at length (F-06 of RELIABILITY.md): every parser that reads client or bundle input,
fuzzed for a wall-clock budget each, with the websockets-fuzzer oracle: only the exceptions each
parser documents may come out, and no input may take longer than ``SLOW_S``.

    .venv/bin/python benchmarks/fuzz_long.py --minutes 10 [--only normalizer ...] [--json F]

Targets: the text normalizer, the timing formats (one target drawing from every parser:
phoneme and viseme lists, Polly marks, Azure viseme events, Praat TextGrid), the audio decoder,
the WebSocket control-message parser and the bundle manifest parser. Inputs are generated from
scratch and mutated from valid seeds (each format's example file, a real recording in five
containers, the default avatar's manifest): a mutated valid file reaches far deeper than random
bytes. Each finding prints its exception; ``tests/ops/test_fuzz_harness.py`` runs every
target for a few seconds so the harness cannot rot.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from avatar_runtime.errors import AudioError, BundleError, TextError  # noqa: E402

SLOW_S = 2.0
"""An input that takes longer than this is a finding (a timeout, in atheris' terms)."""
TIMINGS = ROOT / "tests" / "data" / "timings"
JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=12), inner,
                                                                max_size=6),
    max_leaves=30)
NUMBER = (st.floats() | st.integers(-10**6, 10**6) | st.sampled_from([0, 1e308, -0.0, 2**63])
          | st.text(max_size=6))


def mutated(seed: bytes) -> st.SearchStrategy[bytes]:
    """``seed`` with bytes flipped, cut, spliced or repeated (a byte-level mutator)."""
    @st.composite
    def one(draw: st.DrawFn) -> bytes:
        data = bytearray(seed)
        for _ in range(draw(st.integers(1, 8))):
            op = draw(st.sampled_from(("flip", "cut", "insert", "repeat", "truncate")))
            at = draw(st.integers(0, max(0, len(data) - 1)))
            if op == "flip" and data:
                data[at] ^= 1 << draw(st.integers(0, 7))
            elif op == "cut":
                del data[at:at + draw(st.integers(1, 64))]
            elif op == "insert":
                data[at:at] = draw(st.binary(min_size=1, max_size=16))
            elif op == "repeat":
                data[at:at] = data[at:at + draw(st.integers(1, 256))] * draw(st.integers(1, 4))
            else:
                data = data[:at]
        return bytes(data)

    return one()


def json_mutated(value: object) -> st.SearchStrategy[object]:
    """``value`` (parsed JSON) with one node replaced by any JSON, or removed."""
    paths: list[tuple] = []

    def walk(v: object, path: tuple) -> None:
        paths.append(path)
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, (*path, k))
        elif isinstance(v, list):
            for i, x in enumerate(v):
                walk(x, (*path, i))

    walk(value, ())

    @st.composite
    def one(draw: st.DrawFn) -> object:
        out = json.loads(json.dumps(value))
        path = draw(st.sampled_from(paths))
        if not path:
            return draw(JSON)
        parent = out
        for k in path[:-1]:
            parent = parent[k]
        if draw(st.booleans()):
            parent[path[-1]] = draw(JSON | NUMBER)
        else:
            del parent[path[-1]]
        return out

    return one()


@dataclass
class Target:
    name: str
    strategy: st.SearchStrategy
    call: Callable[[object], object]
    allowed: tuple[type[BaseException], ...]
    examples: int = 0
    findings: list[str] = field(default_factory=list)
    slowest_s: float = 0.0
    inputs: list[object] = field(default_factory=list)
    """The input of each finding (not shrunk: shrinking a slow input takes longer than the
    run), so it can be replayed and made a regression test."""


def _seed_audio() -> list[bytes]:
    import av
    import numpy as np

    from avatar_runtime.audio.tts import EspeakTTS

    speech = EspeakTTS().synthesize("Please bring the blue map.")
    out = []
    for fmt, codec, rate in (("wav", "pcm_s16le", 16000), ("flac", "flac", 16000),
                             ("mp3", "libmp3lame", 22050), ("ogg", "libopus", 48000),
                             ("webm", "libopus", 48000)):
        buf = io.BytesIO()
        with av.open(buf, "w", format=fmt) as c:
            stream = c.add_stream(codec, rate=rate, layout="mono")
            resampler = av.AudioResampler(format=stream.codec_context.codec.audio_formats[0].name,
                                          layout="mono", rate=rate)
            frame = av.AudioFrame.from_ndarray(np.ascontiguousarray(speech.pcm)[None],
                                               format="s16", layout="mono")
            frame.sample_rate = speech.sample_rate_hz
            for f in [*resampler.resample(frame), *resampler.resample(None)]:
                c.mux(stream.encode(f))
            c.mux(stream.encode(None))
        out.append(buf.getvalue()[:200_000])
    return out


def targets() -> list[Target]:
    from avatar_runtime.bundle.manifest import Manifest
    from avatar_runtime.speech.decode import decode_audio
    from avatar_runtime.text.normalize import normalize_text
    from avatar_runtime.text.textgrid import parse_textgrid
    from avatar_runtime.text.timings import (
        parse_azure_visemes,
        parse_phoneme_list,
        parse_polly_marks,
        parse_viseme_list,
    )
    from server.protocol import StreamClose, parse_client

    phonemes = json.loads((TIMINGS / "phonemes.json").read_text())
    visemes = json.loads((TIMINGS / "visemes.json").read_text())
    azure = json.loads((TIMINGS / "azure_visemes.json").read_text())
    polly = (TIMINGS / "polly_marks.jsonl").read_bytes()
    grid = (TIMINGS / "textgrid_short.TextGrid").read_bytes()
    manifest = (ROOT / "avatars" / "default" / "manifest.json").read_bytes()
    audio = _seed_audio()
    messages = [{"type": "say", "text": "Hello there.", "request_id": "r"},
                {"type": "say", "phonemes": phonemes, "style": {"point": [0.1, 0.2]}},
                {"type": "append", "utterance_id": "abc", "text": "more"},
                {"type": "audio_start", "sample_rate_hz": 16000, "style": "happy"},
                {"type": "set_style", "style": {"keyframes": [{"t_s": 0, "preset": "sad"}]}},
                {"type": "interrupt"}, {"type": "end", "utterance_id": "x"}, {"type": "ping"}]
    text = (st.text(max_size=400) | st.text(alphabet=st.characters(codec="ascii"), max_size=400)
            | st.from_regex(r"[0-9$%.,:/ -]{0,60}[A-Za-z]{0,10}", fullmatch=True)
            | st.sampled_from(["\ufdfa" * 300, "1" * 5000, "a" * 50000 + "!", "$" + "9" * 400]))
    return [
        Target("normalizer", text, lambda s: normalize_text(s), (TextError,)),
        Target("timing formats", st.one_of(
            st.tuples(st.just(parse_phoneme_list), json_mutated(phonemes) | JSON),
            st.tuples(st.just(parse_viseme_list), json_mutated(visemes) | JSON),
            st.tuples(st.just(parse_polly_marks), mutated(polly) | st.binary(max_size=400)),
            st.tuples(st.just(parse_azure_visemes), json_mutated(azure) | JSON),
            st.tuples(st.just(parse_textgrid), mutated(grid) | st.binary(max_size=400))),
            lambda pair: pair[0](pair[1]), (TextError,)),
        Target("audio decoder", st.one_of(*(mutated(a) for a in audio), st.binary(max_size=512)),
               lambda b: decode_audio(b, 16000), (AudioError,)),
        Target("control message", st.one_of(
            *(json_mutated(m).map(json.dumps) for m in messages), JSON.map(json.dumps),
            st.text(max_size=200)), lambda s: parse_client(s), (StreamClose, ValueError)),
        Target("manifest", mutated(manifest) | json_mutated(json.loads(manifest)).map(
            lambda v: json.dumps(v).encode()), Manifest.load_json, (BundleError,)),
    ]


def fuzz(target: Target, seconds: float) -> Target:
    """Run ``target`` for ``seconds`` of wall time, in rounds of fresh random examples."""
    deadline = time.monotonic() + seconds

    @settings(max_examples=200, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck),
              phases=[Phase.explicit, Phase.reuse, Phase.generate])
    @given(target.strategy)
    def one(value: object) -> None:
        target.examples += 1
        t0 = time.perf_counter()
        try:
            target.call(value)
        except target.allowed:
            pass
        except Exception:
            target.inputs.append(value)
            raise
        took = time.perf_counter() - t0
        target.slowest_s = max(target.slowest_s, took)
        if took > SLOW_S:
            target.inputs.append(value)
            raise TimeoutError(f"{took:.2f} s on one input")

    while time.monotonic() < deadline and len(target.findings) < 5:
        try:
            one()
        except Exception as exc:  # noqa: BLE001 (a finding: shrunk by hypothesis)
            target.findings.append(f"{type(exc).__name__}: {str(exc)[:300]}")
    return target


def main() -> int:
    from avatar_runtime.session.capacity import cpu_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="per target")
    ap.add_argument("--only", nargs="*", help="target names")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores", flush=True)
    rows = []
    for t in targets():
        if args.only and t.name not in args.only:
            continue
        t0 = time.perf_counter()
        fuzz(t, args.minutes * 60)
        row = {"target": t.name, "examples": t.examples, "seconds": round(time.perf_counter()
                                                                          - t0, 1),
               "slowest_s": round(t.slowest_s, 3), "findings": t.findings}
        rows.append(row)
        print(json.dumps(row), flush=True)
        if t.inputs and args.json is not None:  # replayable: one pickle-free file per input
            keep = args.json.with_suffix("") / t.name.replace(" ", "-")
            keep.mkdir(parents=True, exist_ok=True)
            for i, value in enumerate(t.inputs[:5]):
                data = value if isinstance(value, bytes) else repr(value).encode()
                (keep / f"{i}.bin").write_bytes(data)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 1 if any(r["findings"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
