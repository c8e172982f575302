"""``GrowingClip``: an utterance that is still arriving while it plays.

Three inputs feed one: long text, synthesized sentence by sentence; text streamed into an open
utterance by an LLM front end; and live audio, aligned as it comes. Each appends *parts*
(visemes at the frame rate and, where there is sound, ``rate / fps`` samples per frame) while
``Track`` plays the clip from the other end.

* **Animation.** Frames are computed ``STEP`` at a time from the visemes known so far, with the
  unknown future read as silence (where a finished utterance ends, too). Each computation also
  predicts ``FADE`` frames past its own, and the next one fades in from that prediction, so the
  head and eyes never jump where more visemes arrived between two computations.
* **Underrun.** A frame asked for before its part has arrived is silence (a closed mouth and
  silent audio), and what arrives later goes after it: sound and mouth shift together, so they
  never drift apart. The session waits for live data until just before a frame's slot
  (``AvatarSession``), so this happens only when the input really is late.
* **End.** ``finish`` closes the clip; it then ends where its last part does. An open clip that
  has starved for ``OPEN_TIMEOUT_S`` closes itself.

Thread-safe: parts arrive on other threads than the track's.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from avatar_runtime.animation.animator import Animator, Motion
from avatar_runtime.errors import ParameterError
from avatar_runtime.text.visemes import SIL

STEP = 4
"""Frames computed per animation call (one eye-latent step)."""
FADE = 4
"""Frames each computation predicts past its own, faded into the next."""
OPEN_TIMEOUT_S = 10.0
"""An open clip that has had no part for this long (while it played silence) closes itself."""
OPEN_FRAMES = 10**9
"""The length an open clip reports to ``Track``: it has no end yet."""
MOTION_BLOCK = 3000
"""Frames of motion latents drawn at a time (2 minutes): a clip that grows past them draws
the next block, its first step averaged with the last one's, as the motion bank joins its
windows."""


class GrowingClip:
    """A clip whose visemes and audio arrive while it plays (module docstring).

    Args:
        animator: the bundle's animation models.
        z_style: the utterance's style (128,).
        motion: draws motion latents for n frames (``MotionBank.latents``), or None.
        fps: frames per second.
        rate_hz: the audio's sample rate, or 0 for a silent utterance.
        max_frames: the longest the clip may grow (parts past it are refused).
    """

    def __init__(self, animator: Animator, z_style: np.ndarray,
                 motion: Callable[[int], Motion] | None, *, fps: int, rate_hz: int,
                 max_frames: int) -> None:
        if rate_hz and rate_hz % fps:
            raise ParameterError(f"the audio rate {rate_hz} Hz is not a multiple of {fps} fps")
        self.animator, self.z = animator, np.asarray(z_style, np.float32)
        self._draw, self.fps, self.rate_hz = motion, fps, rate_hz
        self.motion: Motion | None = None
        self.spf = rate_hz // fps
        self.max_frames = max_frames
        self.visemes = np.full(max_frames + 1, SIL, np.int64)  # + the frame that ends it
        self.write = 0
        """Frames known (appended or filled with silence)."""
        self.final = False
        self.underruns = 0
        """Frames played as silence because their part had not arrived."""
        self._audio: list[tuple[int, np.ndarray]] = []  # (first frame, pcm) per part
        self._params: dict[int, np.ndarray] = {}
        self._tail: tuple[int, np.ndarray] | None = None  # (first frame, predicted params)
        self._fed = time.monotonic()
        self._lock = threading.Lock()
        self.on_starve: Callable[[int], None] | None = None
        """Called (on the event loop) with the frames needed when the session can wait no
        longer; a feed may then append what it can (live audio commits its best guess)."""

    def __len__(self) -> int:
        return self.write if self.final else OPEN_FRAMES

    def append(self, visemes: np.ndarray, pcm: np.ndarray | None = None) -> int:
        """Add a part at the end; returns its first frame. ``pcm`` (rate / fps samples per
        frame; shorter is padded with silence, longer cut) is required iff the clip has audio.

        Raises:
            ParameterError: the clip is finished, or would grow past ``max_frames``.
        """
        v = np.asarray(visemes, np.int64).reshape(-1)
        with self._lock:
            if self.final:
                raise ParameterError("this utterance has ended; open a new one")
            if self.write + len(v) > self.max_frames:
                raise ParameterError(f"the utterance would last more than "
                                     f"{self.max_frames / self.fps:g} s")
            start = self.write
            self.visemes[start:start + len(v)] = v
            if self.rate_hz:
                want = len(v) * self.spf
                a = np.zeros(want, np.int16)
                if pcm is not None:
                    p = np.asarray(pcm, np.int16).reshape(-1)[:want]
                    a[:len(p)] = p
                self._audio.append((start, a))
            self.write += len(v)
            self._fed = time.monotonic()
        return start

    def written(self) -> np.ndarray:
        """The visemes of every frame so far, the silence of underruns included: what plays."""
        with self._lock:
            return self.visemes[:self.write].copy()

    def finish(self) -> None:
        """No more parts: the clip ends after the last one."""
        with self._lock:
            self.final = True

    def frame(self, animator: object, t: int) -> np.ndarray:
        """The parameters of frame ``t`` (computed ``STEP`` at a time)."""
        with self._lock:
            if t >= self.write:
                self._underrun(t)
            if t not in self._params:
                self._compute(t)
            out = self._params[t]
            for k in [k for k in self._params if k < t - 2 * STEP]:
                del self._params[k]
            return out

    def audio(self, t: int) -> np.ndarray | None:
        """The samples of frame ``t`` (silence for a filled frame), or None without audio."""
        if not self.rate_hz:
            return None
        with self._lock:
            while len(self._audio) > 1 and self._audio[1][0] <= t - 1:
                self._audio.pop(0)  # parts already played
            for start, pcm in reversed(self._audio):
                if start <= t:
                    a = (t - start) * self.spf
                    if a + self.spf <= len(pcm):
                        return pcm[a:a + self.spf]
                    break
            return np.zeros(self.spf, np.int16)

    def _underrun(self, t: int) -> None:
        """Frames up to ``t`` are silence: the input is late (or over, if it starved)."""
        n = t + 1 - self.write
        if t >= self.max_frames:  # full: this silent frame is its last
            self.final = True
        self.underruns += n
        self.write += n  # visemes there are already SIL; audio() returns silence
        if time.monotonic() - self._fed > OPEN_TIMEOUT_S:
            self.final = True

    def _more_motion(self) -> None:
        """The next ``MOTION_BLOCK`` frames of motion latents, joined at one shared step."""
        assert self._draw is not None
        eyes, pose = self._draw(MOTION_BLOCK)
        if self.motion is None:
            self.motion = (eyes, pose)
            return
        old_eyes, old_pose = self.motion
        ratio = len(eyes) // len(pose)
        pose, eyes = pose.copy(), eyes.copy()
        pose[0] = 0.5 * (old_pose[-1] + pose[0])
        ramp = np.linspace(0.0, 1.0, ratio, dtype=np.float32)[:, None]
        eyes[:ratio] = (1 - ramp) * old_eyes[-ratio:] + ramp * eyes[:ratio]
        self.motion = (np.concatenate([old_eyes, eyes[ratio:]]),
                       np.concatenate([old_pose, pose[1:]]))

    def _compute(self, t: int) -> None:
        """Frames ``[t, t + n)`` and the ``FADE`` predicted after them."""
        n = max(1, min(STEP, self.write - t))
        f = self.animator.fields
        # the future past what is known reads as silence, far enough for the net's field
        horizon = max(self.write, t + n + FADE) + f.receptive_field
        length = f.padded_length(horizon)
        vis = np.full(length, SIL, np.int64)
        vis[:self.write] = self.visemes[:self.write]
        motion = None
        if self._draw is not None:
            while self.motion is None or len(self.motion[1]) < length // f.pose_factor:
                self._more_motion()
            motion = (self.motion[0][:length // f.eyes_factor],
                      self.motion[1][:length // f.pose_factor])
        end = min(length, t + n + FADE)
        out = self.animator.frames(vis, self.z, t, end, motion)
        if self._tail is not None:
            start, pred = self._tail
            k = np.arange(len(out))
            overlap = (k + t - start < len(pred)) & (k < FADE)
            if overlap.any():
                idx = k[overlap]
                w = (idx + 1) / (FADE + 1)
                w = (w * w * (3.0 - 2.0 * w))[:, None]
                out[idx] = (1.0 - w) * pred[idx + t - start] + w * out[idx]
        for i in range(n):
            self._params[t + i] = out[i]
        self._tail = (t + n, out[n:])
