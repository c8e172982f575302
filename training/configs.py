"""Training configs: one dataclass per model whose fields are its constructor arguments, and the
``paper`` / ``cpu`` / ``tiny`` presets of each (STYLE.md section 4).

The face model (paper Sec. 3, ``training/models/face_vae.py``):

| preset | texture scale | encoder channels | params / region | use |
|---|---|---|---|---|
| ``paper`` | 1 (the full atlas rectangle) | 64-128-256-256-256 | ~20 M | a GPU |
| ``cpu`` | 1/2 | 16-32-64-128 | ~2.5 M | the default avatar, trained on 2 cores |
| ``tiny`` | 1/8 | 8-16 | ~0.3 M | tests: trains in seconds |

The paper gives the losses but not the layer sizes; the ``paper`` preset is our reading of a
conventional convolutional VAE at the full crop, the ``cpu`` one is sized so that decoding both
regions costs a few milliseconds per frame on 2 cores (``FaceVAE.flops``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any


@dataclass(frozen=True)
class FaceVAEConfig:
    """Architecture of one region's VAE (mouth or eyes); ``FaceVAE``'s constructor arguments."""

    latent: int = 256
    """Size of z (paper: 256 per region; the bundle schema fixes it)."""
    tex_scale: float = 0.5
    """The VAE works at this fraction of the atlas rectangle, rounded up to a multiple of
    2^len(channels); the decoder's ONNX graph resizes back to the full rectangle."""
    channels: tuple[int, ...] = (16, 32, 64, 128)
    """Encoder conv widths, one stride-2 4x4 conv each; the decoder mirrors them."""
    bottleneck: int = 32
    """1x1-conv width before the encoder's flatten, and the decoder's first feature map."""
    hidden: int = 512
    """Width of the fully connected layer between the conv features (+ b) and z."""
    b_hidden: int = 64
    """Width of the MLP that embeds b for the encoder and decodes b from z."""


@dataclass(frozen=True)
class FaceTrainConfig:
    """One face-model training run (both regions use the same settings)."""

    model: FaceVAEConfig = field(default_factory=FaceVAEConfig)
    steps: int = 5000
    """Optimizer steps per region."""
    batch: int = 32
    lr: float = 5e-4
    """Adam learning rate of the VAE; it decays exponentially to ``lr_final`` x lr."""
    lr_final: float = 0.1
    disc_lr: float = 2e-4
    """Adam learning rate of the patch discriminator (betas 0.5, 0.999, as pix2pix)."""
    disc_channels: tuple[int, ...] = (32, 64, 128)
    w_l1: float = 1.0
    """L1 on the texture (paper: the reconstruction loss)."""
    w_b: float = 1.0
    """MSE on the region's own blendshape weights."""
    w_kl: float = 1e-5
    """The "small KL": weight of KL(q(z|x) || N(0, I)) summed over z's dimensions."""
    w_adv: float = 0.0005
    """Least-squares adversarial loss of the texture (pix2pix-style patch discriminator). The
    paper gives no weight. On our data, at 0.01 the discriminator won outright (its loss fell to
    0.05) and the mouth's validation L1 rose by half; at 0.002 the eyes' validation L1 rose 8%
    and their b RMSE 75% once it switched on (docs/face.md), so the term is kept small."""
    adv_start: float = 0.6
    """The adversarial term is off for this fraction of the steps, then ramps in over 10%:
    the discriminator judges textures only once the autoencoder draws the right shapes."""
    log_every: int = 50
    checkpoint_every: int = 500
    seed: int = 0
    autocast_bf16: bool = True
    """bf16 autocast + channels_last on the CPU (AMX): about half the step time."""


FACE_PRESETS: dict[str, FaceTrainConfig] = {
    "paper": FaceTrainConfig(
        model=FaceVAEConfig(
            tex_scale=1.0, channels=(64, 128, 256, 256, 256), bottleneck=64, hidden=1024
        ),
        steps=30000,
        disc_channels=(64, 128, 256),
    ),
    "cpu": FaceTrainConfig(),
    "tiny": FaceTrainConfig(
        model=FaceVAEConfig(tex_scale=0.125, channels=(8, 16), bottleneck=4, hidden=32, b_hidden=8),
        steps=20,
        batch=4,
        disc_channels=(4, 8),
        adv_start=0.0,
        log_every=5,
        checkpoint_every=10,
        autocast_bf16=False,
    ),
}


def face_preset(name: str, **overrides: Any) -> FaceTrainConfig:
    """The preset ``name`` with top-level fields replaced (``steps=100``)."""
    if name not in FACE_PRESETS:
        raise KeyError(f"unknown face config {name!r}; choose one of {', '.join(FACE_PRESETS)}")
    return replace(FACE_PRESETS[name], **overrides)


def to_dict(config: Any) -> dict[str, Any]:
    """A config as JSON-ready data (tuples become lists)."""
    return asdict(config)


def face_config_from_dict(data: dict[str, Any]) -> FaceTrainConfig:
    """Rebuild a ``FaceTrainConfig`` from ``to_dict`` output (a checkpoint's meta).

    Unknown keys are an error: a checkpoint from another code version must not load silently
    with fields dropped.
    """
    data = dict(data)
    model = _build(FaceVAEConfig, data.pop("model"))
    return replace(_build(FaceTrainConfig, data), model=model)


def _build(cls: type, data: dict[str, Any]) -> Any:
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{cls.__name__} has no fields {sorted(unknown)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
