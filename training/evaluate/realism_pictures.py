"""Before and after, side by side: two sources say the same sentence in four styles, and the
picture shows both at the same moments (the same phonemes), row by row.

A source is an avatar bundle on the runtime path (``bundle:PATH``: animator and motion bank,
face decoders, raster, U-Net, over the bundle's own background) or the synthetic actor itself
(``actor``: the capture's frontal camera). The moments are phonemes of the sentence spread over
it, one of them a bilabial closure; each source times them its own way (a style's tempo
differs), so the columns match by phoneme, not by clock::

    .venv/bin/python -m training.evaluate.realism_pictures --out docs/realism/side_by_side.jpg \\
        [--before bundle:avatars/default] [--after actor] [--sentence "..."]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from training.evaluate.realism import STYLES, speak

SENTENCE = "I really did not expect to see you here today, but maybe it's better this way."
MOMENTS = 4
BILABIAL = ("P", "B", "M")
TILE = 192
LEAD_S = 0.3


def _spoken(phonemes) -> list:
    return [p for p in phonemes if p.phoneme != "sil"]


def pick_moments(phonemes, k: int = MOMENTS) -> list[int]:
    """Indices into the spoken (non-silent) phonemes: ``k`` spread over the sentence, the one
    nearest its first bilabial replaced by it."""
    spoken = _spoken(phonemes)
    picks = [min(len(spoken) - 1, round((i + 0.5) * len(spoken) / k)) for i in range(k)]
    lips = [i for i, p in enumerate(spoken) if p.phoneme.rstrip("012") in BILABIAL]
    if lips:
        nearest = int(np.argmin([abs(p - lips[0]) for p in picks]))
        picks[nearest] = lips[0]
    return sorted(set(picks))


def _frame_of(p, lead_s: float = 0.0, fps: int = 25) -> int:
    return int((lead_s + 0.5 * (p.start_s + p.end_s)) * fps)


def bundle_tiles(bundle: Path, sentence: str, style: str, seed: int) -> tuple[list, list[str]]:
    """(RGB frames at the moments, their phonemes) of ``bundle`` saying ``sentence``."""
    from avatar_runtime.session.engine import Engine
    from avatar_runtime.text.frontend import TextFrontend

    spoken = TextFrontend().run(sentence, lead_s=LEAD_S, trail_s=LEAD_S)
    picks = pick_moments(spoken.phonemes)
    words = _spoken(spoken.phonemes)
    frames = [_frame_of(words[i], LEAD_S) for i in picks]  # the phonemes' clock has no lead
    with Engine(bundle) as engine:
        back = np.asarray(Image.open(bundle / next(iter(engine.manifest.backgrounds.values())))
                          .convert("RGB"), np.float32)  # fmt: skip
        x = speak(engine, spoken.visemes, style, np.random.default_rng(seed))
        rgba = engine.render(x[np.minimum(frames, len(x) - 1)])
    if back.shape[:2] != rgba.shape[1:3]:
        back = np.asarray(Image.fromarray(back.astype(np.uint8)).resize(rgba.shape[2:0:-1]),
                          np.float32)  # fmt: skip
    a = rgba[..., 3:] / 255.0
    rgb = np.rint(rgba[..., :3] * a + back * (1 - a)).astype(np.uint8)
    return list(rgb), [words[i].phoneme for i in picks]


def actor_tiles(sentence: str, style: str, seed: int, size: int = 256) -> tuple[list, list[str]]:
    """(RGB frames at the moments, their phonemes) of the synthetic actor saying ``sentence``."""
    from avatar_runtime.text.frontend import TextFrontend
    from training.data.capture import CaptureRig
    from training.data.motion import perform_take
    from training.data.rig import frontal_camera
    from training.data.textures import TexturePainter
    from training.head.build import build_head

    head, atlas, _ = build_head()
    perf = perform_take(head, TextFrontend(), 250, np.random.default_rng(seed),
                        force_style=(style, 1.0), sentences=[sentence])  # fmt: skip
    picks = pick_moments(perf.phonemes)
    words = _spoken(perf.phonemes)
    frames = np.array([_frame_of(words[i]) for i in picks])
    name, cam = frontal_camera(size)
    mouth, eyes = TexturePainter(head, atlas).paint_batch(perf.w[frames], perf.gaze[frames])
    with CaptureRig(head, atlas, {name: cam}, size=size, seed=seed) as rig:
        rgb = rig.capture(perf.b[frames], perf.pose[frames], mouth, eyes)[name][0]
    return list(rgb), [words[i].phoneme for i in picks]


def tiles_of(source: str, sentence: str, style: str, seed: int) -> tuple[list, list[str]]:
    kind, _, path = source.partition(":")
    if kind == "bundle" and path:
        return bundle_tiles(Path(path), sentence, style, seed)
    if kind == "actor" and not path:
        return actor_tiles(sentence, style, seed)
    raise ValueError(f"unknown source {source!r}: expected bundle:PATH or actor")


def side_by_side(before: str, after: str, out: Path, sentence: str = SENTENCE,
                 seed: int = 3, styles: tuple[str, ...] = STYLES) -> Path:
    """Write the picture: a row per style, each moment as a (before | after) pair."""
    rows = []
    for style in styles:
        a, phones = tiles_of(before, sentence, style, seed)
        b, _ = tiles_of(after, sentence, style, seed)
        rows.append((style, phones, list(zip(a, b, strict=False))))
    n = max(len(r[2]) for r in rows)
    label_w, head_h = 70, 34
    sheet = Image.new("RGB", (label_w + n * 2 * TILE, head_h + len(rows) * TILE), "white")
    draw = ImageDraw.Draw(sheet)
    draw.text((label_w, 2), f"before: {before}    after: {after}", fill="black")
    draw.text((label_w, 16), f'"{sentence}"', fill="black")
    for r, (style, phones, pairs) in enumerate(rows):
        y = head_h + r * TILE
        draw.text((6, y + TILE // 2), style, fill="black")
        for c, (pa, pb) in enumerate(pairs):
            for k, img in enumerate((pa, pb)):
                x = label_w + (2 * c + k) * TILE
                sheet.paste(Image.fromarray(img).resize((TILE, TILE), Image.LANCZOS), (x, y))
            draw.text((label_w + 2 * c * TILE + 4, y + 4), f"/{phones[c]}/", fill="yellow")
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, quality=88)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--before", default="bundle:avatars/default")
    p.add_argument("--after", default="actor")
    p.add_argument("--sentence", default=SENTENCE)
    p.add_argument("--seed", type=int, default=3)
    args = p.parse_args(argv)
    try:
        print(side_by_side(args.before, args.after, args.out, args.sentence, args.seed))
    except ValueError as exc:
        p.error(str(exc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
