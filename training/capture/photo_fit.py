"""One photo of a real face: the detector, the correspondence and the fit, with an overlay.

The one test of the landmark-to-vertex table on a human face (it was built on renders of our
own head). A photo has no calibration, so the camera is a guess: the focal length is the
image width (a 53 degree field of view, a normal lens), the principal point the centre, and
the camera looks at the world origin from ``DISTANCE_M`` in front, as the rig's do; the head
starts where its outer eye corners (about ``EYE_SPAN_M`` apart) put it.

    .venv/bin/python -m training.capture.photo_fit PHOTO --out docs/capture/PHOTO_fit.png
    .venv/bin/python -m training.capture.photo_fit sample:astronaut --bias --out OUT.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from avatar_runtime.render.camera import PinholeCamera, rotation_matrix
from avatar_runtime.render.head import HeadModel
from training.capture.correspondence import load_correspondence
from training.capture.fit import FitConfig, FitResult, fit_take

DISTANCE_M = 0.62
EYE_SPAN_M = 0.091
#: MediaPipe's outer eye corners (the actor's right, left).
EYE_CORNERS = (33, 263)


def photo_camera(width: int, height: int) -> PinholeCamera:
    """The guessed camera of a photo (module docstring)."""
    f = float(width)
    look = PinholeCamera.look_at(np.array([0.0, 0.0, DISTANCE_M]), np.zeros(3), size=8,
                                 fov_y_deg=50.0)  # fmt: skip
    return PinholeCamera(width, height, f, f, (width - 1) / 2, (height - 1) / 2,
                         look.rotation, look.translation)  # fmt: skip


#: The real photos that ship in registry packages: name -> (package, how it is read).
SAMPLES = ("grace_hopper", "astronaut")


def sample_photo(name: str) -> np.ndarray:
    """(H, W, 3) uint8 of a sample photo: matplotlib's ``grace_hopper.jpg`` or scikit-image's
    ``astronaut`` (Eileen Collins, NASA)."""
    if name == "grace_hopper":
        import matplotlib.cbook as cbook
        from PIL import Image

        with cbook.get_sample_data("grace_hopper.jpg") as f, Image.open(f) as im:
            return np.asarray(im.convert("RGB"))
    if name == "astronaut":
        try:
            from skimage import data
        except ImportError as exc:
            raise ImportError("the astronaut photo ships in scikit-image: pip install "
                              "scikit-image (the dev extra has it)") from exc
        return np.ascontiguousarray(data.astronaut()[..., :3])
    raise ValueError(f"unknown sample photo {name!r}; choose one of {', '.join(SAMPLES)}")


def fit_photo(
    image: np.ndarray, detector, head: HeadModel, *, bias: bool = False
) -> tuple[PinholeCamera, np.ndarray, FitResult, np.ndarray]:
    """Detect and fit one photo; returns ``(camera, landmark points, fit, vertices)``.
    ``bias``: with the detector-bias model learned on the synthetic actor (``bias.py``)."""
    found = detector.detect(image[None])
    if not found.found[0]:
        raise ValueError("the detector found no face in the photo")
    lm, vertices, weights = load_correspondence(found.scheme)
    pts = found.points[0]
    cam = photo_camera(image.shape[1], image.shape[0])
    span = float(np.linalg.norm(pts[EYE_CORNERS[0]] - pts[EYE_CORNERS[1]]))
    depth = cam.fx * EYE_SPAN_M / max(span, 1.0)
    centre = pts[lm].mean(axis=0)
    # the head at that depth along the ray through the landmarks' centre (world = head frame)
    ray = np.array([(centre[0] - cam.cx) / cam.fx, (centre[1] - cam.cy) / cam.fy, 1.0])
    eye = -cam.rotation.T @ cam.translation
    # the landmarks' centroid on the head sits that far from the camera; the head's origin is
    # behind it (head coordinates = world at pose 0)
    t0 = eye + cam.rotation.T @ ray * depth - head.vertices[vertices].mean(axis=0)
    init = np.array([0.0, 0.0, 0.0, *t0])
    model = None
    if bias:
        from training.capture.bias import load_bias

        model = load_bias(found.scheme, len(lm))
    result = fit_take({"photo": cam}, {"photo": pts[lm][None]}, head, vertices, weights=weights,
                      init_pose=init, config=FitConfig(), bias=model)  # fmt: skip
    return cam, pts, result, vertices


def overlay(image: np.ndarray, cam: PinholeCamera, head: HeadModel, result: FitResult,
            points: np.ndarray, out: Path) -> Path:  # fmt: skip
    """The photo beside itself with the fitted mesh's face triangles (white), the mapped
    vertices (green) and the detections (red)."""
    from PIL import Image, ImageDraw

    from training.capture.fit import shape_basis

    everything = np.arange(head.n_vertices)
    local = head.vertices.astype(np.float64) + np.einsum(
        "k,kvd->vd", result.b[0], head.blendshapes.astype(np.float64))  # fmt: skip
    if len(result.shape):
        local = local + np.einsum("q,qvd->vd", result.shape, shape_basis(head, everything))
    pose = result.pose[0]
    world = local @ rotation_matrix(pose[:3]).T + pose[3:]
    uv = cam.project(world)
    part = np.asarray(head.part_names)[head.part]
    face = np.isin(part, ("face", "nose", "lips", "eyes"))
    to_cam = world @ cam.rotation.T + cam.translation
    img = Image.fromarray(image).convert("RGB")
    draw = ImageDraw.Draw(img, "RGBA")
    for tri in head.faces:
        if not face[tri].all():
            continue
        a, b, c = to_cam[tri]
        if np.cross(b - a, c - a) @ a > 0:  # facing away from the camera
            continue
        p = [tuple(uv[i]) for i in tri]
        draw.line(p + [p[0]], fill=(255, 255, 255, 45), width=1)
    _, mapped, _ = load_correspondence("mediapipe-478")
    for pts, colour in ((points, (255, 40, 40, 230)), (uv[mapped], (40, 255, 90, 230))):
        for x, y in pts:
            draw.ellipse((x - 1.2, y - 1.2, x + 1.2, y + 1.2), fill=colour)
    both = Image.new("RGB", (2 * img.width, img.height))
    both.paste(Image.fromarray(image).convert("RGB"), (0, 0))
    both.paste(img, (img.width, 0))
    out.parent.mkdir(parents=True, exist_ok=True)
    both.save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> int:
    from PIL import Image

    from training.capture.face_mesh import MediaPipeDetector
    from training.head.build import build_head

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("photo", help=f"an image file, or sample:NAME ({', '.join(SAMPLES)})")
    p.add_argument("--out", required=True)
    p.add_argument("--bias", action="store_true", help="with the detector-bias model")
    args = p.parse_args(argv)
    if args.photo.startswith("sample:"):
        image = sample_photo(args.photo.removeprefix("sample:"))
    else:
        with Image.open(args.photo) as im:
            image = np.asarray(im.convert("RGB"))
    head, _, _ = build_head()
    cam, pts, result, _ = fit_photo(image, MediaPipeDetector(), head, bias=args.bias)
    path = overlay(image, cam, head, result, pts, Path(args.out))
    yaw, pitch = np.degrees(result.pose[0, 1]), np.degrees(result.pose[0, 0])
    print(f"wrote {path}: RMS {result.rms_px[0]:.2f} px over the mapped landmarks, yaw "
          f"{yaw:+.1f} deg, pitch {pitch:+.1f} deg, b {np.round(result.b[0], 2).tolist()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
