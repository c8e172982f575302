"""``avatar render`` / ``avatar bench`` / the command registry, on the default bundle."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from avatar_runtime.cli import build_parser, main
from avatar_runtime.media import read_png_sequence, read_video

pytestmark = pytest.mark.gl


def test_every_package_adds_its_commands() -> None:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in ("render", "bench", "export", "train-face", "train-renderer", "visemes"):
        assert name in sub.choices


def test_render_webm_with_alpha_and_tts(tmp_path, bundle_dir, capsys) -> None:
    out = tmp_path / "hello.webm"
    assert main(["render", "Hello there.", "--tts", "--style", "happy", "--bundle",
                 str(bundle_dir), "-o", str(out)]) == 0
    assert "with TTS audio" in capsys.readouterr().out
    clip = read_video(out)
    assert clip.frames.shape[1:] == (256, 256, 4) and len(clip.frames) > 20
    alpha = clip.frames[..., 3]
    assert alpha[:, 5, 5].max() < 10 and alpha[:, 128, 128].min() > 245
    assert clip.audio is not None and clip.audio.start_s < 0.25
    # the audio starts with the speech, after the 0.2 s lead silence, and ends with the frames
    assert abs(clip.audio.duration_s - len(clip.frames) / 25) < 0.5


def test_render_mp4_over_a_colour_and_pngs(tmp_path, bundle_dir) -> None:
    mp4 = tmp_path / "hi.mp4"
    assert main(["render", "Hi.", "--background", "#204060", "--style", "0.2,-0.3",
                 "--bundle", str(bundle_dir), "-o", str(mp4)]) == 0
    frames = read_video(mp4).frames
    np.testing.assert_allclose(frames[3, 5, 5, :3], (0x20, 0x40, 0x60), atol=6)
    pngs = tmp_path / "frames"
    assert main(["render", "Hi.", "--bundle", str(bundle_dir), "-o", str(pngs)]) == 0
    clip = read_png_sequence(pngs)
    assert len(clip.frames) == len(frames) and clip.frames[0, 5, 5, 3] == 0
    assert main(["render", "Hi.", "--bundle", str(bundle_dir), "-o", str(pngs)]) == 1  # exists


def test_render_errors_are_one_line(tmp_path, bundle_dir, capsys) -> None:
    assert main(["render", "Hi.", "--bundle", str(bundle_dir), "-o",
                 str(tmp_path / "x.avi")]) == 1
    assert main(["render", "Hi.", "--style", "nope", "--bundle", str(bundle_dir), "-o",
                 str(tmp_path / "x.webm")]) == 1
    assert main(["render", "Hi.", "--bundle", str(tmp_path / "missing"), "-o",
                 str(tmp_path / "y.webm")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)
    assert "nope" in err[1] and "happy" in err[1]


def test_bench_without_its_reference_says_how_to_build_it(tmp_path, bundle_dir, capsys) -> None:
    assert main(["bench", "--bundle", str(bundle_dir), "--reference",
                 str(tmp_path / "none.onnx")]) == 1
    assert "python -m exporters reference-unet" in capsys.readouterr().err


def test_render_loads_no_torch(tmp_path, bundle_dir) -> None:
    code = ("import sys; from avatar_runtime.cli import main; "
            f"rc = main(['render', 'Hi.', '--bundle', {str(bundle_dir)!r}, '-o', "
            f"{str(tmp_path / 'a.webm')!r}]); print(rc, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.split()[-2:] == ["0", "False"]


def test_bench_markdown_table() -> None:
    from avatar_runtime.bench import markdown

    fig = {"fps_single": 28.0, "fps_aggregate_2": 29.0, "ttff_ms_p50": 120.0,
           "ttff_ms_p95": 121.0, "stage_ms": {"refine": 24.0},
           "realtime": {"repeated_frac_1": 0.0, "repeated_frac_2": 0.4}}
    result = {**fig, "av_sync_ms_max": 19.5, "peak_rss_mb": 400.0,
              "machine": {"cpu": "x", "cores": 2, "gl_renderer": "llvmpipe", "ort_version": "1",
                          "ort_providers": ["CPUExecutionProvider"], "profile": "cpu",
                          "size": [256, 256], "python": "3.11"},
              "reference": {**fig, "fps_single": 5.0}}
    table = markdown(result)
    assert "| single-stream fps (unpaced) | 28.0 | 5.0 |" in table
    assert "| refine ms/frame | 24.0 | 24.0 |" in table and "40.0%" in table


def test_commands_of_packages_not_installed_are_absent(monkeypatch):
    """The server image has no training package: ``avatar`` still works, without its commands;
    a plugin whose own import is broken still fails loudly."""
    from importlib.metadata import EntryPoint

    import avatar_runtime.cli as cli

    missing = EntryPoint("ghost", "ghost_package.cli:register", cli.ENTRY_POINTS)
    broken = EntryPoint("broken", "server.cli_that_does_not_exist:register", cli.ENTRY_POINTS)
    monkeypatch.setattr(cli, "entry_points", lambda group: [missing])
    parser = cli.build_parser()
    assert "render" in parser.format_help()
    monkeypatch.setattr(cli, "entry_points", lambda group: [broken])
    with pytest.raises(ModuleNotFoundError):
        cli.build_parser()


def test_align_and_render_from_audio(tmp_path, bundle_dir, capsys, speech) -> None:
    import json

    from tests.speech.conftest import SENTENCE, encode

    wav = tmp_path / "take.flac"
    wav.write_bytes(encode(speech.pcm, speech.sample_rate_hz, "flac"))
    assert main(["align", str(wav), "--transcript", SENTENCE, "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert found["method"] in ("sphinx", "warp") and found["transcript"] == SENTENCE
    assert len(found["visemes"]) == round(speech.duration_s * 25)
    assert found["phonemes"][0]["start_s"] == 0 and max(found["visemes"]) > 0
    assert main(["align", str(wav), "--method", "phones"]) == 0
    assert "method phones" in capsys.readouterr().out
    out = tmp_path / "take.webm"
    assert main(["render", "--audio", str(wav), "--bundle", str(bundle_dir), "-o",
                 str(out)]) == 0
    assert "with its audio" in capsys.readouterr().out
    clip = read_video(out)
    # the speech after the 0.2 s lead silence
    assert clip.audio is not None and abs(clip.audio.duration_s - speech.duration_s - 0.2) < 0.1
    assert main(["render", "Hi.", "--audio", str(wav), "-o", str(out)]) == 1
    assert main(["align", str(tmp_path / "missing.wav")]) == 1
    assert "cannot read" in capsys.readouterr().err
