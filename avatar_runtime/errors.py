"""The one error tree of the avatar runtime.

Every failure the runtime reports is an ``AvatarError``; the server maps the subclasses to HTTP and
WebSocket codes in one place. Messages are one sentence and name the file or input at fault::

    AvatarError
    ├── ParameterError              a caller's option is out of range (rate, pitch, voice, ...)
    ├── BundleError                 a bundle cannot be used; ``path`` names the file at fault
    │   ├── ManifestError           manifest.json missing, unparsable or invalid
    │   ├── UnsafePathError         absolute path, "..", symlink, hard link, unlisted file type
    │   ├── ChecksumError           sha256 or size differs from the manifest
    │   ├── ExternalDataError       an ONNX model references external data
    │   ├── OnnxModelError          an ONNX file is unreadable or uses a disallowed op domain
    │   ├── ShapeError              an ONNX model's inputs/outputs differ from the manifest
    │   └── HeadModelError          the head mesh / atlas files are malformed
    ├── RenderError                 the rasterizer cannot run
    │   └── GLUnavailableError      no headless EGL context (names the packages to install)
    ├── TextError                   text or timings cannot become visemes
    │   ├── TextInputError          empty, over-long or unusable text
    │   └── TimingError             phoneme/viseme timings are malformed (names the bad item)
    ├── TTSError                    speech synthesis failed
    │   └── TTSUnavailableError     no TTS engine (names the packages to install)
    ├── AudioError                  audio in cannot be decoded, or holds no speech to align
    │   └── RecognizerUnavailableError  no speech recognizer (names the package to install)
    └── StyleLimitError             an avatar keeps its cap of styles named from examples
"""

from __future__ import annotations

from pathlib import Path


class AvatarError(Exception):
    """Base class of every error the avatar runtime raises on purpose."""


class ParameterError(AvatarError, ValueError):
    """A caller-supplied option (speaking rate, pitch, voice name, ...) is out of range.

    It is also a ``ValueError``, so callers that validate arguments generically still catch it.
    """


class BundleError(AvatarError):
    """A bundle (directory or zip) cannot be used.

    Args:
        message: one sentence that names the fault.
        path: the file at fault, relative to the bundle root where possible.
    """

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        super().__init__(message)
        self.path = None if path is None else str(path)


class ManifestError(BundleError):
    """manifest.json is missing, is not JSON, or does not match the schema."""


class UnsafePathError(BundleError):
    """A bundle entry escapes the bundle, is a link, or has a file type that is not allowed."""


class ChecksumError(BundleError):
    """A file's sha256 or size differs from what the manifest records."""


class ExternalDataError(BundleError):
    """An ONNX model stores tensors outside its own file (refused: path traversal risk)."""


class OnnxModelError(BundleError):
    """An ONNX file cannot be parsed or loaded, or uses an op domain outside the allowlist."""


class ShapeError(BundleError):
    """An ONNX model's input/output names, dtypes or shapes differ from the manifest."""


class HeadModelError(BundleError):
    """The head mesh (npz) or texture atlas (png) is missing arrays or has wrong shapes."""


class RenderError(AvatarError):
    """The rasterizer cannot render (bad arguments, GL failure)."""


class GLUnavailableError(RenderError):
    """No headless OpenGL context can be created; the message names what to install."""


class TextError(AvatarError):
    """Text or timings cannot be turned into visemes."""


class TextInputError(TextError):
    """The text is empty, too long after normalization, or has nothing to speak."""


class TimingError(TextError):
    """Phoneme or viseme timings are malformed; the message names the item at fault.

    Args:
        message: one sentence that names the fault.
        index: the 0-based index of the item at fault, where there is one.
    """

    def __init__(self, message: str, index: int | None = None) -> None:
        super().__init__(message)
        self.index = index


class TTSError(AvatarError):
    """Speech synthesis failed."""


class TTSUnavailableError(TTSError):
    """No speech engine can be loaded; the message names what to install."""


class AudioError(AvatarError):
    """Audio in cannot be used: undecodable, empty, silent, noise, too long, or unalignable."""


class RecognizerUnavailableError(AudioError):
    """Audio without a transcript needs the speech recognizer, which cannot be loaded."""


class StyleLimitError(AvatarError):
    """An avatar keeps its cap of styles named from examples already (the server: 409)."""
