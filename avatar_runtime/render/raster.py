"""Headless OpenGL rasterizer of the head model: I_orig and the binary foreground mask.

One ``Rasterizer`` owns one moderngl standalone context on the EGL backend (Mesa llvmpipe on a
CPU, NVIDIA's EGL on a GPU) and may only be used from the thread that created it: GL contexts are
thread-affine. ``RasterThread`` is that thread for a process: it creates the rasterizer on its own
worker and runs every call there, so callers on any thread (or asyncio, via ``executor``) can
use it.

Per frame: the 6 blendshape weights are blended in the vertex shader (positions and first-order
normals), the head is posed by T and projected by the calibrated pinhole camera, shaded with a
key, fill and ambient light, and textured from the atlas, whose mouth and eye rectangles are
overwritten by that frame's dynamic textures (a sub-rectangle upload; when a frame passes none,
the static atlas region is restored). There is no multisampling: the mask must be exactly binary.
Backfaces (the inside of the head, visible through the mouth) are drawn in a dark throat colour.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from avatar_runtime.errors import GLUnavailableError, RenderError
from avatar_runtime.render.camera import POSE_DIM, PinholeCamera, pose_matrix
from avatar_runtime.render.head import N_BLENDSHAPES, HeadModel, load_head

if TYPE_CHECKING:
    from avatar_runtime.bundle.loader import Bundle

#: The Debian packages that provide headless EGL (the same list as apt-packages.txt).
EGL_PACKAGES = "libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri"

#: The rasterizer's lighting (camera space, OpenCV axes): ``albedo * (AMBIENT + KEY * max(n.key,
#: 0) + FILL * max(n.fill, 0)) + SPEC * max(n.h, 0) ** SPEC_POWER``. The texture stage
#: (``training/capture/texture.py``) inverts it to take albedo from captured frames.
KEY_DIR = np.array([-0.45, -0.55, -0.70]) / np.linalg.norm([-0.45, -0.55, -0.70])
FILL_DIR = np.array([0.70, -0.10, -0.70]) / np.linalg.norm([0.70, -0.10, -0.70])
AMBIENT, KEY, FILL, SPEC, SPEC_POWER = 0.34, 0.62, 0.18, 0.05, 24.0

_VERTEX_SHADER = """
#version 330
uniform mat4 u_model;
uniform mat4 u_view;
uniform mat4 u_proj;
uniform float u_b[6];
in vec3 in_pos;
in vec3 in_normal;
in vec2 in_uv;
in float in_follow;  // the share of the head pose this vertex takes (HeadModel.follow)
in vec3 in_bs0; in vec3 in_bs1; in vec3 in_bs2; in vec3 in_bs3; in vec3 in_bs4; in vec3 in_bs5;
in vec3 in_bn0; in vec3 in_bn1; in vec3 in_bn2; in vec3 in_bn3; in vec3 in_bn4; in vec3 in_bn5;
out vec3 v_normal;
out vec3 v_view_pos;
out vec2 v_uv;
void main() {
    vec3 p = in_pos + u_b[0] * in_bs0 + u_b[1] * in_bs1 + u_b[2] * in_bs2
                    + u_b[3] * in_bs3 + u_b[4] * in_bs4 + u_b[5] * in_bs5;
    vec3 n = in_normal + u_b[0] * in_bn0 + u_b[1] * in_bn1 + u_b[2] * in_bn2
                       + u_b[3] * in_bn3 + u_b[4] * in_bn4 + u_b[5] * in_bn5;
    vec4 world = mix(vec4(p, 1.0), u_model * vec4(p, 1.0), in_follow);
    vec4 view = u_view * world;
    v_view_pos = view.xyz;
    v_normal = mat3(u_view) * mix(n, mat3(u_model) * n, in_follow);
    v_uv = in_uv;
    gl_Position = u_proj * view;
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform sampler2D u_atlas;
uniform vec3 u_key_dir;   // toward the key light, camera space (OpenCV axes)
uniform vec3 u_fill_dir;
in vec3 v_normal;
in vec3 v_view_pos;
in vec2 v_uv;
out vec4 f_color;
void main() {
    if (!gl_FrontFacing) {           // inside of the head, seen through the open mouth
        f_color = vec4(0.06, 0.016, 0.02, 1.0);
        return;
    }
    vec3 n = normalize(v_normal);
    vec3 to_eye = normalize(-v_view_pos);
    vec3 albedo = texture(u_atlas, v_uv).rgb;
    float key = max(dot(n, u_key_dir), 0.0);
    float fill = max(dot(n, u_fill_dir), 0.0);
    float spec = pow(max(dot(n, normalize(u_key_dir + to_eye)), 0.0), $SPEC_POWER);
    vec3 c = albedo * ($AMBIENT + $KEY * key + $FILL * fill) + $SPEC * spec;
    f_color = vec4(clamp(c, 0.0, 1.0), 1.0);
}
"""
for _name, _value in (("SPEC_POWER", SPEC_POWER), ("AMBIENT", AMBIENT), ("KEY", KEY),
                     ("FILL", FILL), ("SPEC", SPEC)):
    _FRAGMENT_SHADER = _FRAGMENT_SHADER.replace("$" + _name, repr(_value))


@dataclass(frozen=True)
class RasterFrames:
    """Rasterizer output for N frames.

    Attributes:
        rgba: (N, H, W, 4) uint8, I_orig with alpha 255 on the head and 0 elsewhere.
        mask: (N, H, W) bool, the binary foreground mask (alpha > 0).
    """

    rgba: np.ndarray
    mask: np.ndarray


def create_egl_context(device_index: int | None = None) -> Any:
    """A standalone moderngl context on EGL, or ``GLUnavailableError`` naming what to install."""
    try:
        import moderngl
    except ImportError as exc:  # pragma: no cover - moderngl is a base dependency
        raise GLUnavailableError(f"moderngl is not installed ({exc}); run `make install`") from exc
    kwargs: dict[str, Any] = {"backend": "egl", "require": 330}
    if device_index is not None:
        kwargs["device_index"] = device_index
    try:
        return moderngl.create_standalone_context(**kwargs)
    except Exception as exc:  # glcontext raises bare Exception / OSError for a missing EGL
        raise GLUnavailableError(
            f"cannot create a headless EGL OpenGL 3.3 context ({exc}); install the EGL packages "
            f"with `apt-get install {EGL_PACKAGES}` (or `make install`), or on an NVIDIA GPU run "
            "the container with NVIDIA_DRIVER_CAPABILITIES including 'graphics'"
        ) from exc


def _rgba(image: np.ndarray) -> np.ndarray:
    """A C-contiguous (H, W, 4) uint8 copy-free view where possible: RGBA uploads are about 7x
    faster than RGB on llvmpipe (no format conversion in the driver); alpha is ignored."""
    if image.shape[2] == 4:
        return np.ascontiguousarray(image)
    out = np.empty(image.shape[:2] + (4,), dtype=np.uint8)
    out[..., :3] = image
    out[..., 3] = 255
    return out


def _as_vector(name: str, value: np.ndarray, n: int) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (n,):
        raise RenderError(f"{name} must be {n} finite numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise RenderError(f"{name} must be {n} finite numbers, got {a.tolist()}")
    return a


class Rasterizer:
    """Renders the head with blendshapes, pose, camera and dynamic textures (one GL thread).

    Args:
        head: the head model.
        atlas: (H, W, 3|4) uint8 static texture atlas.
        camera: the calibrated camera; it is rescaled to ``size``.
        size: output (width, height) in pixels.
        device_index: EGL device to use (``None``: the default device).
    """

    def __init__(
        self,
        head: HeadModel,
        atlas: np.ndarray,
        camera: PinholeCamera,
        size: tuple[int, int],
        *,
        device_index: int | None = None,
    ) -> None:
        if atlas.dtype != np.uint8 or atlas.ndim != 3 or atlas.shape[2] not in (3, 4):
            raise RenderError(f"atlas must be (H, W, 3|4) uint8, got {atlas.shape} {atlas.dtype}")
        if (atlas.shape[1], atlas.shape[0]) != tuple(head.atlas_size):
            raise RenderError(
                f"atlas is {atlas.shape[1]}x{atlas.shape[0]} but the head's UV rectangles were "
                f"made for {head.atlas_size[0]}x{head.atlas_size[1]}"
            )
        self._thread = threading.get_ident()
        self.head = head
        self.size = (int(size[0]), int(size[1]))
        self.camera = camera.scaled(*self.size)
        self._atlas = _rgba(atlas)
        self._rects = {
            "mouth": head.mouth_rect.pixels(*head.atlas_size),
            "eyes": head.eyes_rect.pixels(*head.atlas_size),
        }
        self._static = {  # the atlas under each region, to restore it when a frame has no texture
            name: np.ascontiguousarray(self._atlas[y : y + h, x : x + w])
            for name, (x, y, w, h) in self._rects.items()
        }
        self._dirty = {"mouth": False, "eyes": False}
        self.ctx = create_egl_context(device_index)
        # Read once here: glGetString answers only on the thread that owns the context.
        self.renderer = str(self.ctx.info["GL_RENDERER"])
        """The GL renderer string (e.g. ``llvmpipe (LLVM 15.0.6, 256 bits)``)."""
        self.gl_version = str(self.ctx.info["GL_VERSION"])
        """The GL version string."""
        self._setup()

    def texture_shape(self, region: str) -> tuple[int, int]:
        """(height, width) in pixels that the dynamic texture of ``region`` must have."""
        _, _, w, h = self._rects[region]
        return h, w

    def _setup(self) -> None:
        ctx, head = self.ctx, self.head
        self.prog = ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        cols = [head.vertices, head.normals, head.uvs, head.follow[:, None]]
        cols += [head.blendshapes[k] for k in range(N_BLENDSHAPES)]
        cols += [head.blendshape_normals[k] for k in range(N_BLENDSHAPES)]
        data = np.ascontiguousarray(np.concatenate(cols, axis=1), dtype=np.float32)
        # 16 vertex attributes: exactly the minimum GL 3.3 guarantees (GL_MAX_VERTEX_ATTRIBS).
        names = ["in_pos", "in_normal", "in_uv", "in_follow"]
        names += [f"in_bs{k}" for k in range(N_BLENDSHAPES)]
        names += [f"in_bn{k}" for k in range(N_BLENDSHAPES)]
        fmt = "3f 3f 2f 1f " + " ".join(["3f"] * 2 * N_BLENDSHAPES)
        self._vbo = ctx.buffer(data.tobytes())
        self._ibo = ctx.buffer(np.ascontiguousarray(head.faces, dtype=np.uint32).tobytes())
        self.vao = ctx.vertex_array(
            self.prog, [(self._vbo, fmt, *names)], self._ibo, index_element_size=4
        )
        h, w = self._atlas.shape[:2]
        self.texture = ctx.texture((w, h), 4, self._atlas.tobytes())  # row 0 = image top = v 0
        self.texture.filter = (ctx.LINEAR, ctx.LINEAR)
        self.texture.repeat_x = self.texture.repeat_y = False
        self.fbo = ctx.framebuffer(
            color_attachments=[ctx.renderbuffer(self.size, 4)],
            depth_attachment=ctx.depth_renderbuffer(self.size),
        )
        self._write_camera()
        # Fixed GL state: the context is private to this rasterizer, so it is set once.
        self.ctx.enable(self.ctx.DEPTH_TEST)
        self.ctx.disable(self.ctx.CULL_FACE)  # backfaces are the inside of the mouth
        self.ctx.front_face = "cw"  # the projection flips y (see PinholeCamera.projection_matrix)
        self.texture.use(0)
        self.prog["u_key_dir"].value = tuple(KEY_DIR)  # from the camera's upper left (y down)
        self.prog["u_fill_dir"].value = tuple(FILL_DIR)
        self.prog["u_atlas"].value = 0

    def _write_camera(self) -> None:
        self.prog["u_view"].write(self.camera.view_matrix().T.astype("f4").tobytes())
        self.prog["u_proj"].write(self.camera.projection_matrix().T.astype("f4").tobytes())

    def set_camera(self, camera: PinholeCamera) -> None:
        """Render from ``camera`` from now on (rescaled to the output size); one context can
        serve every camera of a capture rig."""
        self._check_thread()
        self.camera = camera.scaled(*self.size)
        self._write_camera()

    def _check_thread(self) -> None:
        if threading.get_ident() != self._thread:
            raise RenderError(
                "the rasterizer was used from a thread other than the one that owns "
                "its GL context; go through RasterThread"
            )

    def _write_region(self, region: str, tex: np.ndarray | None) -> None:
        x, y, w, h = self._rects[region]
        if tex is None:
            if self._dirty[region]:  # restore the static atlas under this region
                self.texture.write(
                    self._static[region],
                    viewport=(x, y, w, h),
                )
                self._dirty[region] = False
            return
        tex = np.asarray(tex)
        if (
            tex.dtype != np.uint8
            or tex.shape[:2] != (h, w)
            or tex.ndim != 3
            or tex.shape[2] not in (3, 4)
        ):
            raise RenderError(
                f"the {region} texture must be ({h}, {w}, 3|4) uint8, got {tex.shape} {tex.dtype}"
            )
        self.texture.write(_rgba(tex), viewport=(x, y, w, h))
        self._dirty[region] = True

    def _draw(
        self, b: np.ndarray, pose: np.ndarray, mouth: np.ndarray | None, eyes: np.ndarray | None
    ) -> None:
        b = _as_vector("blendshape weights b", b, N_BLENDSHAPES)
        pose = _as_vector("pose T", pose, POSE_DIM)
        self._write_region("mouth", mouth)
        self._write_region("eyes", eyes)
        self.prog["u_b"].write(b.astype("f4").tobytes())
        self.prog["u_model"].write(pose_matrix(pose).T.astype("f4").tobytes())
        self.fbo.use()
        self.ctx.clear(0.0, 0.0, 0.0, 0.0)
        self.vao.render()

    def render(
        self,
        b: np.ndarray,
        pose: np.ndarray,
        *,
        mouth: np.ndarray | None = None,
        eyes: np.ndarray | None = None,
    ) -> RasterFrames:
        """Render one frame; returns RasterFrames with N = 1."""
        return self.render_batch(
            np.asarray(b)[None],
            np.asarray(pose)[None],
            mouth=None if mouth is None else mouth[None],
            eyes=None if eyes is None else eyes[None],
        )

    def render_batch(
        self,
        b: np.ndarray,
        pose: np.ndarray,
        *,
        mouth: np.ndarray | None = None,
        eyes: np.ndarray | None = None,
    ) -> RasterFrames:
        """Render N frames: ``b`` (N, 6), ``pose`` (N, 6), textures (N, h, w, 3|4) or None."""
        self._check_thread()
        b, pose = np.asarray(b), np.asarray(pose)
        n = b.shape[0] if b.ndim == 2 else -1
        if n < 1 or pose.shape[:1] != (n,):
            raise RenderError(
                f"b and pose must be (N, 6) with the same N >= 1, got {b.shape} and {pose.shape}"
            )
        for name, tex in (("mouth", mouth), ("eyes", eyes)):
            if tex is not None and len(tex) != n:
                raise RenderError(f"{name} textures: {len(tex)} for {n} frames")
        w, h = self.size
        rgba = np.empty((n, h, w, 4), dtype=np.uint8)
        for i in range(n):
            self._draw(
                b[i],
                pose[i],
                None if mouth is None else mouth[i],
                None if eyes is None else eyes[i],
            )
            self.fbo.read_into(rgba[i], components=4)
        return RasterFrames(rgba=rgba, mask=rgba[..., 3] > 0)

    def close(self) -> None:
        """Release the GL objects and the context (from the owning thread)."""
        self._check_thread()
        self.ctx.release()


class RasterThread:
    """The one thread that owns a ``Rasterizer`` and its GL context.

    ``executor`` is a single-worker pool; use it with ``loop.run_in_executor`` from asyncio, or call
    ``render``/``render_batch`` here, which block until the GL thread is done.
    """

    def __init__(
        self,
        head: HeadModel,
        atlas: np.ndarray,
        camera: PinholeCamera,
        size: tuple[int, int],
        *,
        device_index: int | None = None,
    ) -> None:
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gl")
        try:
            self.rasterizer: Rasterizer = self.executor.submit(
                Rasterizer, head, atlas, camera, size, device_index=device_index
            ).result()
        except BaseException:
            self.executor.shutdown(wait=True)
            raise

    @classmethod
    def from_bundle(
        cls, bundle: Bundle, size: tuple[int, int] | None = None, *, device_index: int | None = None
    ) -> RasterThread:
        """A rasterizer for a verified bundle: its head, atlas and serving camera.

        ``size`` defaults to the manifest's ``output_size``.
        """
        head, atlas = load_head(bundle)
        camera = PinholeCamera.from_spec(bundle.manifest.camera)
        return cls(
            head,
            atlas,
            camera,
            size or tuple(bundle.manifest.output_size),
            device_index=device_index,
        )

    @property
    def renderer(self) -> str:
        """The GL renderer string."""
        return self.rasterizer.renderer

    def set_camera(self, camera: PinholeCamera) -> None:
        """``Rasterizer.set_camera`` on the GL thread."""
        self.executor.submit(self.rasterizer.set_camera, camera).result()

    def render(
        self, b: np.ndarray, pose: np.ndarray, **textures: np.ndarray | None
    ) -> RasterFrames:
        """``Rasterizer.render`` on the GL thread."""
        return self.executor.submit(self.rasterizer.render, b, pose, **textures).result()

    def render_batch(
        self, b: np.ndarray, pose: np.ndarray, **textures: np.ndarray | None
    ) -> RasterFrames:
        """``Rasterizer.render_batch`` on the GL thread."""
        return self.executor.submit(self.rasterizer.render_batch, b, pose, **textures).result()

    def close(self) -> None:
        """Release the context on its own thread, then stop the thread."""
        try:
            self.executor.submit(self.rasterizer.close).result()
        finally:
            self.executor.shutdown(wait=True)

    def __enter__(self) -> RasterThread:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
