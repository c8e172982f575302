"""The offline writers round-trip frames, alpha and audio, and refuse what they cannot write.

Frames are 64x64: an opaque disc moving left to right over a transparent background, plus a fixed
half-transparent square in a corner. Audio is 22050 Hz int16 (espeak's rate) with a click at a
known time, so A/V alignment is checked through each codec's delay handling.
"""

from __future__ import annotations

import wave

import av
import numpy as np
import pytest

from avatar_runtime.errors import ParameterError
from avatar_runtime.media import (
    composite_over,
    open_writer,
    output_kind,
    read_png_sequence,
    read_video,
    write_video,
)

N, S, FPS, RATE = 30, 64, 25, 22050
DISC_RGB = (200, 60, 40)
HALF_RGB, HALF_A = (40, 80, 220), 128
CLICK_S = 0.4
#: samples per encoded audio frame at 48 kHz: the allowed duration error.
AUDIO_FRAME_S = {"opus": 960 / 48000, "aac": 1024 / 48000, "pcm_s16le": 0.0}


def disc_centre(i: int) -> tuple[int, int]:
    return 32, 16 + i  # (y, x)


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    yy, xx = np.mgrid[:S, :S]
    out = np.zeros((N, S, S, 4), np.uint8)
    for i in range(N):
        cy, cx = disc_centre(i)
        out[i][(yy - cy) ** 2 + (xx - cx) ** 2 <= 10**2] = (*DISC_RGB, 255)
        out[i, 50:62, 50:62] = (*HALF_RGB, HALF_A)
    return out


@pytest.fixture(scope="module")
def pcm() -> np.ndarray:
    """1.0 s of quiet tone with a loud 10 ms click at CLICK_S."""
    t = np.arange(RATE) / RATE
    x = 300 * np.sin(2 * np.pi * 220 * t)
    click = slice(int(CLICK_S * RATE), int((CLICK_S + 0.01) * RATE))
    x[click] = 20000 * np.sin(2 * np.pi * 1000 * t[click])
    return x.astype(np.int16)


def check_alpha_round_trip(clip, frames: np.ndarray, tol: int) -> None:
    assert clip.frames.shape == frames.shape and clip.frames.dtype == np.uint8
    for i in (0, N // 2, N - 1):
        cy, cx = disc_centre(i)
        got = clip.frames[i].astype(int)
        assert got[cy, cx, 3] >= 250
        assert np.abs(got[cy, cx, :3] - DISC_RGB).max() <= tol
        assert got[5, 5, 3] <= 5 and got[60, 5, 3] <= 5  # outside everything
        assert abs(got[56, 56, 3] - HALF_A) <= tol
        assert np.abs(got[56, 56, :3] - HALF_RGB).max() <= tol


def check_audio(clip, pcm: np.ndarray) -> None:
    audio = clip.audio
    assert audio is not None
    assert abs(audio.duration_s - len(pcm) / RATE) <= AUDIO_FRAME_S[audio.codec] + 1e-6
    assert abs(audio.start_s) < 1e-3
    # The click lands where it was: the codec delay (Opus pre-skip, AAC priming) is undone.
    onset = np.argmax(np.abs(audio.pcm.astype(int)) > 5000) / audio.sample_rate_hz
    assert abs(audio.start_s + onset - CLICK_S) < 0.005


def video_start_s(path) -> float:
    with av.open(str(path)) as c:
        frame = next(c.decode(video=0))
        return float(frame.time)


@pytest.mark.parametrize("codec", ["vp8", "vp9"])
def test_webm_keeps_alpha_and_opus_audio(tmp_path, frames, pcm, codec) -> None:
    path = tmp_path / "clip.webm"
    with open_writer(path, size=(S, S), codec=codec, audio_rate_hz=RATE) as w:
        assert (w.kind, w.path) == ("webm", path)
        w.write(frames[:10])
        w.write_audio(pcm)
        for f in frames[10:]:
            w.write(f)
        assert w.frames_written == N
    clip = read_video(path)
    assert clip.fps == FPS
    check_alpha_round_trip(clip, frames, tol=12)
    assert clip.audio.codec == "opus" and clip.audio.sample_rate_hz == 48000
    check_audio(clip, pcm)
    assert video_start_s(path) == 0.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.webm"]  # no .partial left


def test_mp4_is_composited_over_the_background(tmp_path, frames, pcm) -> None:
    bg = (30, 160, 90)
    path = write_video(tmp_path / "clip.mp4", frames, background=bg, audio=pcm,
                       audio_rate_hz=RATE)
    clip = read_video(path)
    assert clip.frames.shape == frames.shape and clip.fps == FPS
    assert (clip.frames[..., 3] == 255).all()
    got = clip.frames.astype(int)
    for i in (0, N - 1):
        cy, cx = disc_centre(i)
        assert np.abs(got[i, 5, 5, :3] - bg).max() <= 6  # outside: the colour
        assert np.abs(got[i, cy, cx, :3] - DISC_RGB).max() <= 12
        half = composite_over(frames[i, 56, 56], bg).astype(int)
        assert np.abs(got[i, 56, 56, :3] - half).max() <= 12
    assert clip.audio.codec == "aac"
    check_audio(clip, pcm)
    assert video_start_s(path) == 0.0


def test_png_sequence_is_exact_and_has_a_wav(tmp_path, frames, pcm) -> None:
    path = tmp_path / "frames"
    with open_writer(f"{path}/", audio_rate_hz=RATE) as w:
        assert w.kind == "png"
        w.write(frames)
        w.write_audio(pcm[:1000])  # chunks append
        w.write_audio(pcm[1000:])
    assert (path / "frame_000000.png").is_file() and (path / "frame_000029.png").is_file()
    with wave.open(str(path / "audio.wav"), "rb") as wav:
        assert (wav.getnchannels(), wav.getsampwidth(), wav.getframerate()) == (1, 2, RATE)
    clip = read_png_sequence(path)
    assert clip.fps is None
    np.testing.assert_array_equal(clip.frames, frames)
    np.testing.assert_array_equal(clip.audio.pcm, pcm)
    check_alpha_round_trip(read_video(path), frames, tol=0)
    check_audio(clip, pcm)


def test_chunked_audio_matches_whole_and_may_come_before_frames(tmp_path, frames, pcm) -> None:
    path = tmp_path / "late.webm"
    with open_writer(path, audio_rate_hz=RATE) as w:  # size from the first frame
        for chunk in np.array_split(pcm, 7):
            w.write_audio(chunk)
        w.write(frames)
    assert w.audio_samples_written == len(pcm)
    clip = read_video(path)
    assert len(clip.frames) == N
    check_audio(clip, pcm)


def test_png_directory_refused_unless_overwrite(tmp_path, frames) -> None:
    out = tmp_path / "frames"
    write_video(out, frames)
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(ParameterError, match="overwrite"):
        open_writer(out)
    write_video(out, frames[:5], overwrite=True)
    assert len(read_png_sequence(out).frames) == 5  # the old 30 frames are gone
    assert (out / "notes.txt").read_text() == "keep me"


def test_existing_file_refused_unless_overwrite(tmp_path, frames) -> None:
    path = write_video(tmp_path / "a.webm", frames[:3])
    with pytest.raises(ParameterError, match="overwrite"):
        open_writer(path)
    write_video(path, frames[:4], overwrite=True)
    assert len(read_video(path).frames) == 4


@pytest.mark.parametrize("name", ["a.webm", "a.mp4", "frames"])
def test_error_inside_with_removes_partial_output(tmp_path, frames, name) -> None:
    with pytest.raises(RuntimeError), open_writer(tmp_path / name, audio_rate_hz=RATE) as w:
        w.write(frames[:5])
        w.write_audio(np.zeros(RATE, np.int16))
        raise RuntimeError("render failed")
    assert list(tmp_path.iterdir()) == []


def test_pre_existing_empty_directory_is_kept_empty_on_error(tmp_path, frames) -> None:
    out = tmp_path / "frames"
    out.mkdir()
    with pytest.raises(ParameterError), open_writer(out) as w:
        w.write(frames[:3])
        w.write(np.zeros((32, 32, 4), np.uint8))  # size change
    assert out.is_dir() and list(out.iterdir()) == []


@pytest.mark.parametrize("name", ["a.webm", "a.mp4", "frames"])
def test_closing_without_frames_is_an_error(tmp_path, name) -> None:
    with pytest.raises(ParameterError, match="no frames"), open_writer(tmp_path / name):
        pass
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["a.avi", "a.gif", "clip.mkv", "a.png"])
def test_unknown_output_kind_names_the_accepted_ones(tmp_path, name) -> None:
    with pytest.raises(ParameterError, match=r"\.webm.*\.mp4.*directory"):
        open_writer(tmp_path / name)
    assert list(tmp_path.iterdir()) == []


def test_output_kind_from_the_path() -> None:
    assert output_kind("x/clip.WEBM") == "webm"
    assert output_kind("clip.mp4") == "mp4"
    assert output_kind("out/frames") == "png"
    assert output_kind("out/frames.v2/") == "png"


@pytest.mark.parametrize(("name", "kwargs"), [
    ("a.webm", {"codec": "h264"}),
    ("a.mp4", {"codec": "vp8"}),
    ("frames", {"codec": "vp8"}),
    ("a.webm", {"fps": 0}),
    ("a.webm", {"fps": 25.0}),
    ("a.webm", {"size": (63, 64)}),
    ("a.mp4", {"background": (256, 0, 0)}),
    ("a.mp4", {"background": (1, 2)}),
    ("a.webm", {"audio_rate_hz": 0}),
    ("frames", {"options": {"crf": "10"}}),
])
def test_bad_options_are_refused(tmp_path, name, kwargs) -> None:
    with pytest.raises(ParameterError):
        open_writer(tmp_path / name, **kwargs)


@pytest.mark.parametrize("bad", [
    np.zeros((64, 64, 4), np.float32),
    np.zeros((64, 64, 3), np.uint8),
    np.zeros((64, 64), np.uint8),
    np.zeros((2, 2, 64, 64, 4), np.uint8),
    np.zeros((64, 63, 4), np.uint8),
])
def test_bad_frames_are_refused(tmp_path, bad) -> None:
    w = open_writer(tmp_path / "a.webm")
    with pytest.raises(ParameterError):
        w.write(bad)
    w.abort()
    assert list(tmp_path.iterdir()) == []


def test_size_change_and_closed_writer_are_refused(tmp_path, frames) -> None:
    w = open_writer(tmp_path / "a.webm", size=(S, S))
    with pytest.raises(ParameterError, match="64x64"):
        w.write(np.zeros((32, 32, 4), np.uint8))
    w.write(frames[:2])
    w.close()
    w.close()  # idempotent
    with pytest.raises(ParameterError, match="closed"):
        w.write(frames[:1])


@pytest.mark.parametrize("bad", [np.zeros(10, np.float32), np.zeros((10, 2), np.int16)])
def test_bad_audio_is_refused(tmp_path, bad) -> None:
    with open_writer(tmp_path / "a.webm", audio_rate_hz=RATE) as w:
        w.write(np.zeros((S, S, 4), np.uint8))
        with pytest.raises(ParameterError, match="int16"):
            w.write_audio(bad)


def test_audio_needs_a_rate(tmp_path, frames) -> None:
    with open_writer(tmp_path / "a.webm") as w:
        w.write(frames[:1])
        with pytest.raises(ParameterError, match="audio_rate_hz"):
            w.write_audio(np.zeros(10, np.int16))


def test_composite_over_is_straight_alpha() -> None:
    rgba = np.array([[[200, 100, 0, 0], [200, 100, 0, 255], [200, 100, 0, 128]]], np.uint8)
    out = composite_over(rgba, (0, 50, 250))
    assert out.dtype == np.uint8 and out.shape == (1, 3, 3)
    assert out[0, 0].tolist() == [0, 50, 250]
    assert out[0, 1].tolist() == [200, 100, 0]
    assert out[0, 2].tolist() == [100, 75, 125]  # (c*128 + bg*127) / 255, rounded
    batch = np.zeros((2, 4, 4, 4), np.uint8)
    assert composite_over(batch, (1, 2, 3)).shape == (2, 4, 4, 3)
    with pytest.raises(ParameterError):
        composite_over(np.zeros((4, 4, 3), np.uint8), (0, 0, 0))


def test_png_reader_refuses_a_gap(tmp_path, frames) -> None:
    out = write_video(tmp_path / "frames", frames[:3])
    (out / "frame_000001.png").unlink()
    with pytest.raises(ParameterError, match="frame numbers"):
        read_png_sequence(out)


def test_encoder_failures_leave_nothing_behind(tmp_path, frames) -> None:
    with pytest.raises(ValueError):  # PyAV: unknown pixel format, raised at open
        open_writer(tmp_path / "a.webm", options={"pix_fmt": "no-such-format"})
    # VP8 cannot carry alpha with altref frames: libvpx refuses to open on the first frame.
    with pytest.raises(av.error.FFmpegError), open_writer(
            tmp_path / "b.webm", options={"auto-alt-ref": "1"}) as w:
        w.write(frames[:2])
    assert list(tmp_path.iterdir()) == []


def test_reader_refuses_a_missing_path(tmp_path) -> None:
    with pytest.raises(ParameterError, match="does not exist"):
        read_video(tmp_path / "nothing.webm")
