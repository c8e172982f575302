"""Fixtures for the session tests: the committed default bundle, its models and its engine.

The default bundle (``avatars/default``) is real: the models trained by ``make face``,
``make animation`` and ``make renderer`` and exported by ``avatar export``, so these tests run
the product's actual pipeline.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avatar_runtime.animation.animator import Animator
from avatar_runtime.animation.motion import MotionBank
from avatar_runtime.bundle import Role, load_bundle

BUNDLE = Path(__file__).resolve().parents[2] / "avatars" / "default"


@pytest.fixture(scope="session")
def bundle_dir() -> Path:
    return BUNDLE


@pytest.fixture(scope="session")
def bundle():
    with load_bundle(BUNDLE) as b:
        yield b


@pytest.fixture(scope="session")
def animator(bundle) -> Animator:
    return Animator(bundle.model(Role.ANIMATION_NET), bundle.model(Role.EYES_PRIOR_DECODER),
                    bundle.model(Role.POSE_PRIOR_DECODER))


@pytest.fixture(scope="session")
def motion(bundle, animator) -> MotionBank:
    return MotionBank.load(bundle.path_of(bundle.manifest.motion_bank), animator.fields)


@pytest.fixture(scope="session")
def presets(bundle) -> dict[str, np.ndarray]:
    return {n: np.asarray(p.z_style, np.float32) for n, p in bundle.manifest.styles.items()}


@pytest.fixture(scope="session")
def jaw(bundle):
    """params (N, 518) -> how open the jaw is per frame (N,): the mouth decoder's blendshape
    weights projected on the head's ``jaw_open`` expression (1 = fully open)."""
    from avatar_runtime.render.head import HeadModel

    head = HeadModel.load_npz(bundle.path_of(bundle.manifest.head.mesh))
    d = head.expr_to_b[head.expression_names.index("jaw_open")]
    mouth = bundle.model(Role.FACE_MOUTH_DECODER)

    def jaw_open(params: np.ndarray) -> np.ndarray:
        b = mouth(z_mouth=np.ascontiguousarray(params[:, :256], np.float32))["b_mouth"]
        return b @ d / (d @ d)

    return jaw_open


@pytest.fixture(scope="session")
def engine(bundle):
    """The GL engine of the default bundle (cpu profile), once per test session."""
    from avatar_runtime.session import Engine

    with Engine(bundle, "cpu") as e:
        yield e
