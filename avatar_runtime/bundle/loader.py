"""``load_bundle``: a bundle directory or ``.zip`` -> a verified ``Bundle`` (RELIABILITY.md item 8).

Verification runs before any model reaches ONNX Runtime and never unpickles anything:

1. a ``.zip`` is extracted, member by member, into a private temporary directory the ``Bundle``
   owns (no absolute or ``..`` names, no symlink members, no duplicates, bounded member count and
   total size); from then on it is checked exactly like a directory;
2. the tree is walked without following links: symlinks (files or directories), special files and
   any file that ``manifest.json`` does not list are refused;
3. ``manifest.json`` is parsed into the ``Manifest`` model (paths, extensions, cross references);
4. every listed file must be a regular file with one hard link, the recorded size and sha256
   (hashed in chunks from the same descriptor that was checked);
5. every ``.onnx`` file is scanned (``onnx_scan``): no external data, op domains in the allowlist;
6. every component gets an ORT session whose inputs and outputs must match its ``ComponentSpec``.

Each failure is a ``BundleError`` subclass whose one-sentence message names the file at fault.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import stat
import threading
import weakref
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType

from avatar_runtime.bundle.archive import extract_zip
from avatar_runtime.bundle.manifest import (
    MANIFEST_NAME,
    ComponentSpec,
    FileEntry,
    Manifest,
    Role,
    path_problem,
)
from avatar_runtime.bundle.onnx_model import OnnxModel
from avatar_runtime.bundle.onnx_scan import scan_onnx
from avatar_runtime.errors import (
    BundleError,
    ChecksumError,
    ExternalDataError,
    ManifestError,
    OnnxModelError,
    UnsafePathError,
)
from avatar_runtime.profiles import Profile, get_profile

ALLOWED_DOMAINS = frozenset({"", "ai.onnx", "com.microsoft"})
"""ONNX op domains a bundle model may use or import."""

MAX_ENTRIES = 10_000
"""Most files and directories a bundle tree may hold (bounds the walk)."""
MAX_MANIFEST_BYTES = 16 << 20
"""Largest manifest.json accepted."""

_CHUNK = 1 << 20
_OPEN_FLAGS = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)


class Bundle:
    """A verified bundle: its root directory, its manifest and its ONNX models.

    Made by ``load_bundle``. A bundle loaded from a zip owns the temporary directory it was
    extracted to; ``close()`` (or leaving a ``with`` block) removes it. Models already created stay
    usable after ``close()``; new ones cannot be made.

    Attributes:
        root: the directory holding ``manifest.json``.
        manifest: the validated manifest.
        source: the path ``load_bundle`` was given (directory or zip).
        profile: the profile the components were loaded with at load time.
    """

    def __init__(
        self,
        root: Path,
        manifest: Manifest,
        *,
        source: Path,
        profile: Profile,
        tempdir: Path | None = None,
    ) -> None:
        """Hold already verified parts; use ``load_bundle`` rather than calling this.

        Args:
            root: the verified bundle directory.
            manifest: its parsed manifest.
            source: what ``load_bundle`` was given.
            profile: the default profile of ``model()``.
            tempdir: a zip's extraction directory, removed by ``close()``; None for a directory.
        """
        self.root = root
        self.manifest = manifest
        self.source = source
        self.profile = profile
        self._models: dict[tuple[Role, Profile], OnnxModel] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._cleanup = (
            None
            if tempdir is None
            else weakref.finalize(self, shutil.rmtree, str(tempdir), ignore_errors=True)
        )

    @property
    def components(self) -> Mapping[Role, ComponentSpec]:
        """The manifest's components by role."""
        return self.manifest.components

    @property
    def closed(self) -> bool:
        """Whether ``close()`` was called."""
        return self._closed

    def path_of(self, relpath: str) -> Path:
        """Return the on-disk path of a file the manifest lists.

        Raises:
            ManifestError: the manifest does not list ``relpath``.
            BundleError: the bundle is closed.
        """
        self._check_open(relpath)
        self.manifest.entry(relpath)
        return self.root.joinpath(*relpath.split("/"))

    def model(self, role: Role | str, profile: Profile | None = None) -> OnnxModel:
        """Return the ``OnnxModel`` of a component, creating it on first use for ``profile``.

        A model for a profile other than the load profile is created lazily; its file is hashed
        and scanned again first, so a file changed since loading is refused.

        Args:
            role: the component role.
            profile: providers and threads (per role: ``Profile.for_role``); defaults to the
                profile given to ``load_bundle``.

        Raises:
            ManifestError: the manifest has no component with that role.
            BundleError: the bundle is closed and the model was not created before.
        """
        try:
            key_role = Role(role)
        except ValueError:
            raise ManifestError(
                f"{role!r} is not a component role known to {MANIFEST_NAME}.", path=MANIFEST_NAME
            ) from None
        p = self.profile if profile is None else profile
        return self._model(key_role, p.for_role(key_role.value), verify=True)

    def _model(self, role: Role, profile: Profile, *, verify: bool) -> OnnxModel:
        spec = self.manifest.components.get(role)
        if spec is None:
            raise ManifestError(
                f"{MANIFEST_NAME} declares no {role.value} component.", path=MANIFEST_NAME
            )
        with self._lock:
            cached = self._models.get((role, profile))
            if cached is not None:
                return cached
            self._check_open(spec.path)
            if verify:
                data = _read_verified(self.root, self.manifest.entry(spec.path), keep=True)
                _check_onnx(spec.path, data or b"", spec)
            model = OnnxModel(self.path_of(spec.path), spec, profile, label=spec.path)
            self._models[(role, profile)] = model
            return model

    def _check_open(self, relpath: str) -> None:
        if self._closed:
            raise BundleError(
                f"Bundle {self.manifest.name} is closed, so {relpath} cannot be opened.",
                path=relpath,
            )

    def close(self) -> None:
        """Remove the temporary directory of a zip bundle; safe to call twice."""
        self._closed = True
        if self._cleanup is not None:
            self._cleanup()

    def __enter__(self) -> Bundle:
        """Return the bundle itself."""
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Close the bundle."""
        self.close()

    def __repr__(self) -> str:
        """Show the name and the source path."""
        return f"Bundle({self.manifest.name!r}, source={str(self.source)!r})"


def load_bundle(path: str | os.PathLike[str], profile: Profile | None = None) -> Bundle:
    """Verify a bundle directory or ``.zip`` and load its ONNX components.

    Args:
        path: a directory with ``manifest.json`` at its root, or a ``.zip`` of such a directory
            (``manifest.json`` at the zip root). A symlink to the directory itself is followed;
            symlinks inside it are refused.
        profile: the profile the component sessions are created with; defaults to ``cpu``.

    Returns:
        The verified ``Bundle``; close it (or use ``with``) to remove a zip's extraction directory.

    Raises:
        BundleError: ``path`` is neither a directory nor a readable zip, or a file cannot be read.
        ManifestError: ``manifest.json`` is missing or invalid, or a listed file is missing.
        UnsafePathError: a link, special file, unlisted file, unsafe zip member or oversized zip.
        ChecksumError: a file's size or sha256 differs from the manifest.
        ExternalDataError: an ONNX file references external data.
        OnnxModelError: an ONNX file is malformed, uses a disallowed domain or cannot be loaded.
        ShapeError: a component's inputs or outputs differ from its ``ComponentSpec``.
    """
    source = Path(path)
    profile = profile if profile is not None else get_profile("cpu")
    tempdir: Path | None = None
    if source.is_dir():
        root = source.resolve(strict=True)
    elif source.is_file() and source.suffix.lower() == ".zip":
        tempdir = root = extract_zip(source)
    else:
        raise BundleError(f"Bundle path {source} is neither a directory nor a .zip file.", source)
    try:
        manifest = _verify_tree(root, source.name if tempdir is not None else root.name)
        bundle = Bundle(root, manifest, source=source, profile=profile, tempdir=tempdir)
        for role in manifest.components:
            bundle._model(role, profile.for_role(role.value), verify=False)
    except BaseException:
        if tempdir is not None:
            shutil.rmtree(tempdir, ignore_errors=True)
        raise
    return bundle


def _verify_tree(root: Path, display: str) -> Manifest:
    """Run checks 2-5 of the module docstring on a bundle directory and return its manifest.

    ``display`` names the bundle in messages (the zip's name for an extracted zip).
    """
    found = _walk(root, display)
    if MANIFEST_NAME not in found:
        raise ManifestError(f"Bundle {display} has no {MANIFEST_NAME} at its root.", MANIFEST_NAME)
    text = _read_manifest(root / MANIFEST_NAME)
    manifest = Manifest.load_json(text)
    listed = {entry.path for entry in manifest.files}
    for rel in sorted(found - listed - {MANIFEST_NAME}):
        why = "" if path_problem(rel) is None else " (and its type or name is not allowed)"
        raise UnsafePathError(f"Bundle file {rel} is not listed in {MANIFEST_NAME}{why}.", rel)
    for entry in manifest.files:
        if entry.path not in found:
            raise ManifestError(
                f"{MANIFEST_NAME} lists {entry.path}, which is missing from the bundle.", entry.path
            )
    specs = {spec.path: spec for spec in manifest.components.values()}
    for entry in manifest.files:
        is_onnx = entry.path.endswith(".onnx")
        data = _read_verified(root, entry, keep=is_onnx)
        if is_onnx:
            _check_onnx(entry.path, data or b"", specs.get(entry.path))
    return manifest


def _walk(root: Path, display: str) -> set[str]:
    """Return the POSIX relative paths of all regular files under ``root``, refusing links."""
    found: set[str] = set()
    stack: list[tuple[Path, str]] = [(root, "")]
    entries = 0
    while stack:
        directory, prefix = stack.pop()
        try:
            with os.scandir(directory) as it:
                children = sorted(it, key=lambda e: e.name)
        except OSError as exc:
            raise BundleError(
                f"Bundle directory {prefix or '.'} cannot be listed ({exc.strerror}).", prefix
            ) from None
        for child in children:
            rel = prefix + child.name
            entries += 1
            if entries > MAX_ENTRIES:
                raise UnsafePathError(
                    f"Bundle {display} holds more than {MAX_ENTRIES} entries (at {rel}).", rel
                )
            mode = child.stat(follow_symlinks=False).st_mode
            if stat.S_ISLNK(mode):
                what = "directory" if child.is_dir() else "file"
                raise UnsafePathError(
                    f"Bundle entry {rel} is a symbolic link ({what}), which bundles do not allow.",
                    rel,
                )
            if stat.S_ISDIR(mode):
                stack.append((Path(child.path), rel + "/"))
            elif stat.S_ISREG(mode):
                found.add(rel)
            else:
                raise UnsafePathError(
                    f"Bundle entry {rel} is neither a regular file nor a directory.", rel
                )
    return found


def _read_manifest(path: Path) -> bytes:
    try:
        with os.fdopen(os.open(path, _OPEN_FLAGS), "rb") as f:
            st = os.fstat(f.fileno())
            if st.st_nlink != 1:
                raise UnsafePathError(
                    f"{MANIFEST_NAME} has {st.st_nlink} hard links, but bundle files need one.",
                    MANIFEST_NAME,
                )
            data = f.read(MAX_MANIFEST_BYTES + 1)
    except OSError as exc:
        raise BundleError(
            f"{MANIFEST_NAME} cannot be read ({exc.strerror}).", MANIFEST_NAME
        ) from None
    if len(data) > MAX_MANIFEST_BYTES:
        raise ManifestError(
            f"{MANIFEST_NAME} is larger than {MAX_MANIFEST_BYTES} bytes.", MANIFEST_NAME
        )
    return data


def _read_verified(root: Path, entry: FileEntry, *, keep: bool) -> bytes | None:
    """Check a listed file (regular, one link, inside root, size, sha256); return it if ``keep``."""
    rel = entry.path
    full = root.joinpath(*rel.split("/"))
    try:
        if not full.resolve(strict=True).is_relative_to(root):
            raise UnsafePathError(f"Bundle file {rel} resolves outside the bundle.", rel)
        fd = os.open(full, _OPEN_FLAGS)
    except OSError as exc:
        # O_NOFOLLOW turns a symlink swapped in after the walk into ELOOP.
        raise UnsafePathError(
            f"Bundle file {rel} cannot be opened ({exc.strerror}).", rel
        ) from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise UnsafePathError(f"Bundle file {rel} is not a regular file.", rel)
        if st.st_nlink != 1:
            raise UnsafePathError(
                f"Bundle file {rel} has {st.st_nlink} hard links, but bundle files need one.", rel
            )
        if st.st_size != entry.size:
            raise ChecksumError(
                f"Bundle file {rel} has {st.st_size} bytes, but {MANIFEST_NAME} records"
                f" {entry.size}.",
                rel,
            )
        digest = hashlib.sha256()
        chunks: list[bytes] = []
        size = 0
        while chunk := f.read(_CHUNK):
            digest.update(chunk)
            size += len(chunk)
            if keep:
                chunks.append(chunk)
    if size != entry.size or digest.hexdigest() != entry.sha256:
        raise ChecksumError(
            f"Bundle file {rel} has sha256 {digest.hexdigest()[:16]}..., but {MANIFEST_NAME}"
            f" records {entry.sha256[:16]}....",
            rel,
        )
    return b"".join(chunks) if keep else None


def _check_onnx(rel: str, data: bytes, spec: ComponentSpec | None) -> None:
    """Refuse external data, op domains outside ``ALLOWED_DOMAINS`` and a wrong default opset."""
    scan = scan_onnx(data, rel)
    if scan.has_external_data:
        where = f" (in {scan.external_locations[0]!r})" if scan.external_locations else ""
        raise ExternalDataError(
            f"ONNX file {rel} keeps tensor data outside itself{where}, which bundles do not allow.",
            rel,
        )
    domains = scan.op_domains | {domain for domain, _ in scan.opset_imports}
    bad = sorted(domains - ALLOWED_DOMAINS)
    if bad:
        allowed = ", ".join(repr(d) for d in sorted(ALLOWED_DOMAINS))
        raise OnnxModelError(
            f"ONNX file {rel} uses op domain {bad[0]!r}, which is not one of {allowed}.", rel
        )
    if spec is not None and spec.opset is not None and scan.opset("") != spec.opset:
        raise OnnxModelError(
            f"ONNX file {rel} imports default-domain opset {scan.opset('')}, but {MANIFEST_NAME}"
            f" records {spec.opset}.",
            rel,
        )
