"""Evaluation of the aligner (docs/speech.md): timings from audio against the engine's truth.

Two TTS engines speak held-out sentences, and each reports the true phone timings of its own
audio:

* espeak-ng, as the variant ``en-us+f3`` at rate 0.9 and pitch 65 (the aligner's warp speaks
  ``en-us`` at its own tempo, so the two signals differ); truth from its phoneme events;
* flite (Debian ``flite``), voices slt, rms, awb and kal, with a more natural, concatenative or
  statistical voice; truth from ``flite -psdur`` (each segment's end time).

For each engine and method (with a transcript: auto, warp, sphinx; without: words, phones)
it prints

* boundary error, median and p90 in ms: the two timings are mapped to visemes and merged into
  segments; the segment label sequences are matched (difflib), and the boundaries between two
  matched segments are compared (phone sets differ between engines, viseme classes do not);
* viseme frame accuracy: the share of 25 fps frames whose viseme agrees;
* lip error: the lip vertices (mm, head at rest) of the default avatar's animation from the
  aligned timings against the same animation (same style, no motion noise) from the truth,
  with the same figure for the rule "closed mouth" (all silence) beside it for scale;
* CPU seconds per second of audio, warm (the decoders are loaded before the timing).

The first ``--dev`` sentences were the only ones looked at while the aligner was written; the
figures are over the rest.

    .venv/bin/python benchmarks/eval_speech.py [--sentences N] [--json out.json]
"""

from __future__ import annotations

import argparse
import difflib
import json
import subprocess
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
from machine import machine_line

from avatar_runtime.audio.tts import EspeakTTS
from avatar_runtime.bundle.loader import load_bundle
from avatar_runtime.errors import AudioError
from avatar_runtime.render.head import load_head
from avatar_runtime.session.engine import MOUTH, Engine
from avatar_runtime.speech.aligner import Aligner, Alignment
from avatar_runtime.speech.decode import decode_audio
from avatar_runtime.text.frames import FPS, sample_frames
from avatar_runtime.text.timings import TimedPhoneme, phonemes_to_visemes
from avatar_runtime.text.visemes import SIL

SENTENCES = [
    # dev: looked at while writing the aligner
    "Hello, I am your assistant. How can I help you today?",
    "The weather tomorrow will be sunny with a light breeze from the west.",
    "Please hold the line while I check your booking.",
    "Maybe we should meet again next week, on Thursday afternoon.",
    "I'm sorry, but I could not find that file anywhere.",
    "Turn left at the bakery, then walk straight for two blocks.",
    # held out
    "Your parcel was delivered this morning and left by the front door.",
    "Could you spell your family name for me, please?",
    "The museum opens at nine and closes early on public holidays.",
    "She bought fresh bread, a jar of honey and some ripe peaches.",
    "We have updated our privacy policy to explain how your data is used.",
    "If the problem persists, restart the router and wait a minute.",
    "Thank you for calling, have a wonderful evening.",
    "The train to Boston is running about twenty minutes late.",
    "My favourite colour used to be purple, but now I prefer green.",
    "Remember to water the plants before you leave on Friday.",
    "The committee will announce the winners at the end of the month.",
    "Would you like me to play some relaxing music while you work?",
    "A gentle wind moved through the tall grass beside the river.",
    "Your appointment with the dentist is confirmed for Monday at ten.",
    "Big brown bears rarely visit the village in the middle of summer.",
    "Please do not forget to bring your passport and a printed ticket.",
    "I think the answer is probably somewhere in the second chapter.",
    "Fifty people joined the meeting, which lasted almost three hours.",
    "The chef prepared a spicy soup with peppers, beans and fresh lime.",
    "Let me know if there is anything else that I can do for you.",
]
FLITE_VOICES = ("slt", "rms", "awb", "kal")
# flite's phones outside the 39 of ARPAbet, to their nearest ARPAbet phone
FLITE_EXTRA = {"ax": "AH", "axr": "ER", "dx": "D", "el": "L", "em": "M", "en": "N", "ix": "IH",
               "nx": "N"}
METHODS = (("auto", True), ("warp", True), ("sphinx", True), ("words", False),
           ("phones", False))


def espeak_take(tts: EspeakTTS, text: str) -> tuple[bytes, list[TimedPhoneme]]:
    speech = tts.synthesize(text, voice="en-us+f3", rate=0.9, pitch=65)
    with tempfile.NamedTemporaryFile(suffix=".wav") as f:
        from avatar_runtime.audio.tts import write_wav

        write_wav(f.name, speech)
        return Path(f.name).read_bytes(), speech.phonemes


def flite_take(voice: str, text: str) -> tuple[bytes, list[TimedPhoneme]]:
    with tempfile.TemporaryDirectory() as d:
        wav = Path(d) / "a.wav"
        out = subprocess.run(["flite", "-voice", voice, "-psdur", "-t", text, "-o", str(wav)],
                             check=True, capture_output=True, text=True).stdout
        phones, start = [], 0.0
        for item in out.split():
            name, end = item.rsplit(":", 1)
            name = "sil" if name == "pau" else FLITE_EXTRA.get(name, name.upper())
            phones.append(TimedPhoneme(name, start,
                                       float(end)))
            start = float(end)
        return wav.read_bytes(), phones


def segments(phonemes: list[TimedPhoneme], end_s: float) -> list[tuple[int, float]]:
    """(viseme, start_s) of each run of one viseme."""
    items = phonemes_to_visemes(phonemes, max_duration_s=end_s + 5)
    out: list[tuple[int, float]] = []
    for it in items:
        if it.end_s <= it.start_s:
            continue
        if out and out[-1][0] == it.viseme:
            continue
        out.append((it.viseme, it.start_s))
    return out


def boundary_errors(truth: list[TimedPhoneme], pred: list[TimedPhoneme], end_s: float
                    ) -> list[float]:
    a, b = segments(truth, end_s), segments(pred, end_s)
    sm = difflib.SequenceMatcher(a=[v for v, _ in a], b=[v for v, _ in b], autojunk=False)
    errs = []
    for block in sm.get_matching_blocks():
        for k in range(1, block.size):  # the boundary between two matched segments
            errs.append(abs(a[block.a + k][1] - b[block.b + k][1]))
    return errs


def frames_of(phonemes: list[TimedPhoneme], duration_s: float) -> np.ndarray:
    items = phonemes_to_visemes(phonemes, max_duration_s=duration_s + 5)
    return sample_frames(items, fps=FPS, duration_s=duration_s, max_duration_s=duration_s + 5)


class Lips:
    """Lip vertices (mm) of the default avatar's animation of a viseme sequence."""

    def __init__(self, bundle: str) -> None:
        self.engine = Engine(load_bundle(bundle), "cpu")
        head, _ = load_head(self.engine.bundle)
        mask = head.part_mask("lips")
        self.base, self.shapes = head.vertices[mask], head.blendshapes[:, mask]
        self.z = self.engine.z_style(None)

    def __call__(self, visemes: np.ndarray) -> np.ndarray:
        x = self.engine.animator.whole(visemes, self.z)
        b = self.engine.mouth(z_mouth=np.ascontiguousarray(x[:, MOUTH]))["b_mouth"]
        return (self.base[None] + np.einsum("tk,klc->tlc", b, self.shapes)) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dev", type=int, default=6)
    ap.add_argument("--sentences", type=int, default=len(SENTENCES))
    ap.add_argument("--bundle", default="avatars/default")
    ap.add_argument("--json")
    ap.add_argument("--methods", default=",".join(m for m, _ in METHODS),
                    help="comma-separated subset of the methods")
    args = ap.parse_args()
    print(machine_line())
    tts = EspeakTTS()
    aligner = Aligner(tts)
    # warm-up, not timed: the decoders load on first use (0.6 s of CPU, once per process)
    warm = decode_audio(espeak_take(tts, SENTENCES[0])[0], 22050)
    for method, with_text in METHODS:
        aligner.align(warm, SENTENCES[0] if with_text else None, method=method)
    lips = Lips(str(Path(__file__).resolve().parent.parent / args.bundle))
    texts = SENTENCES[args.dev:args.sentences]
    takes: dict[str, list] = {"espeak-ng": [], "flite": []}
    for i, text in enumerate(texts):
        takes["espeak-ng"].append((text, *espeak_take(tts, text)))
        takes["flite"].append((text, *flite_take(FLITE_VOICES[i % len(FLITE_VOICES)], text)))
    results = {}
    for engine, items in takes.items():
        for method, with_text in METHODS:
            if method not in args.methods.split(","):
                continue
            errs, agree, frames, lip, lip_closed, cpu, audio_s, failed = [], 0, 0, [], [], 0, 0, 0
            used: Counter[str] = Counter()
            for text, data, truth in items:
                audio = decode_audio(data, 22050)
                truth = [TimedPhoneme(p.phoneme, min(p.start_s, audio.duration_s),
                                      min(p.end_s, audio.duration_s)) for p in truth
                         if p.start_s < audio.duration_s]  # flite's last end rounds up
                t0 = time.process_time()
                try:
                    got: Alignment = aligner.align(audio, text if with_text else None,
                                                   method=method)
                except AudioError:
                    failed += 1
                    continue
                cpu += time.process_time() - t0
                used[got.method] += 1
                audio_s += audio.duration_s
                errs += boundary_errors(truth, got.phonemes, audio.duration_s)
                tv, pv = frames_of(truth, audio.duration_s), got.visemes()
                n = min(len(tv), len(pv))
                agree += int((tv[:n] == pv[:n]).sum())
                frames += n
                lt, lp = lips(tv[:n]), lips(pv[:n])
                lc = lips(np.full(n, SIL))
                lip.append(float(np.linalg.norm(lt - lp, axis=2).mean()))
                lip_closed.append(float(np.linalg.norm(lt - lc, axis=2).mean()))
            ms = np.asarray(errs) * 1e3
            row = {"boundary_median_ms": float(np.median(ms)) if ms.size else None,
                   "boundary_p90_ms": float(np.percentile(ms, 90)) if ms.size else None,
                   "viseme_accuracy": agree / frames if frames else None,
                   "lip_mm": float(np.mean(lip)) if lip else None,
                   "lip_mm_closed_mouth": float(np.mean(lip_closed)) if lip else None,
                   "cpu_s_per_audio_s": cpu / audio_s if audio_s else None,
                   "failed": failed, "takes": len(items),
                   "ran": dict(used)}
            results[f"{engine}/{method}"] = row
            print(f"{engine:9s} {method:7s} {'transcript' if with_text else 'audio only':10s} "
                  + "  ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                              for k, v in row.items()), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
