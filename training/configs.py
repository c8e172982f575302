"""Training configs: one dataclass per model whose fields are its constructor arguments, and the
``paper`` / ``cpu`` / ``tiny`` presets of each (STYLE.md section 4).

The face model (paper Sec. 3, ``training/models/face_vae.py``):

| preset | texture scale | encoder channels | params / region | decoder GFLOP / frame | use |
|---|---|---|---|---|---|
| ``paper`` | 1 (the full atlas rectangle) | 64-128-256-256-256 | 11.8-12.1 M | 11.9-12.6 | a GPU |
| ``cpu`` | 1/2 | 16-32-64-128 | 2.35-2.45 M | 0.23-0.25 | the default avatar |
| ``tiny`` | 1/8 | 8-16 | 0.1 M | 0.002 | tests: trains in seconds |

The paper gives the losses but not the layer sizes; the ``paper`` preset is our reading of a
conventional convolutional VAE at the full crop, the ``cpu`` one is sized so that decoding both
regions costs about 8.5 ms per frame on 2 cores (``FaceVAE.decoder_flops``, docs/face.md).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from typing import Any, get_type_hints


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
    """bf16 autocast + channels_last on the CPU: about half the step time with AMX. Used only
    where the CPU has AMX (``step_loop.use_bf16``); elsewhere the run is fp32."""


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
    """The face preset ``name`` with top-level fields replaced (``steps=100``)."""
    return _preset(FACE_PRESETS, "face", name, overrides)


def animation_preset(name: str, **overrides: Any) -> AnimationTrainConfig:
    """The animation preset ``name`` with top-level fields replaced."""
    return _preset(ANIMATION_PRESETS, "animation", name, overrides)


def _preset(presets: dict[str, Any], what: str, name: str, overrides: dict[str, Any]) -> Any:
    if name not in presets:
        raise KeyError(f"unknown {what} config {name!r}; choose one of {', '.join(presets)}")
    return replace(presets[name], **overrides)


def to_dict(config: Any) -> dict[str, Any]:
    """A config as JSON-ready data (tuples become lists)."""
    return asdict(config)


def config_from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild the dataclass ``cls`` (nested dataclasses too) from ``to_dict`` output.

    Unknown keys are an error: a checkpoint from another code version must not load silently
    with fields dropped. Missing keys take the field's default.
    """
    hints = get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{cls.__name__} has no fields {sorted(unknown)}")
    values = {}
    for k, v in data.items():
        if is_dataclass(hints[k]):
            values[k] = config_from_dict(hints[k], v)
        else:
            values[k] = tuple(v) if isinstance(v, list) else v
    return cls(**values)


def face_config_from_dict(data: dict[str, Any]) -> FaceTrainConfig:
    """``config_from_dict`` for the face model's run config (a checkpoint's meta)."""
    return config_from_dict(FaceTrainConfig, data)


# --- The animation model (paper Sec. 4, training/models/{sequence_vae,style_encoder,...}.py) ---


@dataclass(frozen=True)
class SequenceVAEConfig:
    """A prior's architecture; ``SequenceVAE``'s constructor arguments (with the frame size)."""

    blocks: int = 2
    """N, encoding/decoding blocks, each pooling time by 2 (paper: eyes 2, pose 4)."""
    channels: int = 128
    """Filters of every conv (paper: 128)."""
    latent: int = 128
    """Feature size of the latent sequence (paper: 128)."""
    kernel: int = 3
    """Conv kernel (paper: 3, padding 1)."""


@dataclass(frozen=True)
class StyleEncoderConfig:
    """``StyleEncoder``: 1D convs over the 518-d parameter sequence, pooled over time."""

    channels: int = 128
    """Filters (paper: 128)."""
    kernel: int = 9
    """Kernel (paper: 9, padding 4)."""
    layers: int = 4
    """Conv layers (not given in the paper)."""
    style: int = 128
    """Size of z_style (paper: 128; the bundle schema fixes it)."""


@dataclass(frozen=True)
class AnimationNetConfig:
    """``AnimationNet``: viseme IDs + z_style -> X_mouth and the priors' latent sequences."""

    channels: int = 128
    """Filters (paper: 128)."""
    kernel: int = 9
    """Kernel (paper: 9, padding 4)."""
    layers: int = 6
    """Conv layers before the heads (not given in the paper)."""
    n_visemes: int = 15
    """Viseme vocabulary (OVR-15)."""
    style: int = 128
    """Size of z_style."""
    mouth: int = 256
    """Size of one frame of X_mouth (z_mouth)."""
    eyes_latent: int = 128
    """Feature size of Z_eyes (the eye prior's latent)."""
    pose_latent: int = 128
    """Feature size of Z_pose (the pose prior's latent)."""
    eyes_factor: int = 4
    """Frames per Z_eyes step (2^N of the eye prior)."""
    pose_factor: int = 16
    """Frames per Z_pose step (2^N of the pose prior)."""
    dropout: float = 0.0
    """Dropout after every conv while training (not in the paper; the cpu preset's few minutes
    of performance need it: see docs/animation.md)."""


@dataclass(frozen=True)
class StyleVAE2DConfig:
    """``StyleVAE2D``: fully connected, two hidden layers (paper: 1024), 128-d <-> 2-d."""

    style: int = 128
    hidden: int = 1024
    latent: int = 2


@dataclass(frozen=True)
class AnimationTrainConfig:
    """One animation-model run: the two priors, then the style encoder and animation net end to
    end, then the 2D style VAE (paper Sec. 4.3)."""

    eyes_prior: SequenceVAEConfig = field(default_factory=lambda: SequenceVAEConfig(blocks=2))
    pose_prior: SequenceVAEConfig = field(default_factory=lambda: SequenceVAEConfig(blocks=4))
    style: StyleEncoderConfig = field(default_factory=StyleEncoderConfig)
    anim: AnimationNetConfig = field(default_factory=AnimationNetConfig)
    style2d: StyleVAE2DConfig = field(default_factory=StyleVAE2DConfig)
    prior_steps: int = 3000
    """Steps of each prior (paper: ~25k iterations for the whole model)."""
    anim_steps: int = 6000
    """Steps of the style encoder + animation net."""
    style2d_steps: int = 3000
    batch: int = 32
    """Sequences per batch (paper: 32)."""
    lr_prior: float = 1e-3
    """Adam learning rate of the priors (paper: 1e-3)."""
    lr_anim: float = 5e-4
    """Adam learning rate of the animation model (paper: 5e-4)."""
    lr_style2d: float = 1e-3
    gamma: float = 0.96
    """ExponentialLR factor (paper: 0.96), applied every ``decay_every`` steps."""
    decay_every: int = 250
    min_s: float = 2.5
    """Shortest training sequence in seconds (paper: 2.5)."""
    max_s: float = 10.0
    """Longest training sequence in seconds (paper: 10)."""
    w_kl_prior: float = 1e-4
    """lambda_prior (paper: 1e-4)."""
    w_kl_style: float = 1e-4
    """lambda_style (paper: 1e-4)."""
    w_kl_2d: float = 1e-3
    """KL weight of the 2D style VAE (not given in the paper)."""
    clip_grad: float | None = 1.0
    """The animation and style2d stages' gradient-norm clip (not in the paper; None: none).
    Unclipped, the cpu config's animation stage on the 24-take default diverged at step 2475 of
    6000 (loss 1.2 to 765, the style KL 1e2 to 2e5) and had not recovered by step 3000
    (docs/animation.md)."""
    checkpoint_every: int = 500
    seed: int = 0
    autocast_bf16: bool = True
    """bf16 autocast on the CPU: with AMX, the animation stage's step at 250 frames, batch 32,
    goes from 0.64 s to 0.23 s. Used only where the CPU has AMX (``step_loop.use_bf16``)."""
    use_style: bool = True
    """False: the paper's ablation without the style encoder (the animation net gets z_style = 0
    and no style2d stage runs)."""


ANIMATION_PRESETS: dict[str, AnimationTrainConfig] = {
    "paper": AnimationTrainConfig(prior_steps=25000, anim_steps=25000, style2d_steps=10000),
    "cpu": AnimationTrainConfig(anim=AnimationNetConfig(dropout=0.2)),
    "tiny": AnimationTrainConfig(
        eyes_prior=SequenceVAEConfig(blocks=2, channels=16, latent=128),
        pose_prior=SequenceVAEConfig(blocks=4, channels=16, latent=128),
        style=StyleEncoderConfig(channels=16, layers=2),
        anim=AnimationNetConfig(channels=16, layers=2),
        style2d=StyleVAE2DConfig(hidden=32),
        prior_steps=4, anim_steps=4, style2d_steps=4, batch=4, min_s=0.5, max_s=1.5,
        checkpoint_every=2,
        autocast_bf16=False,
    ),
}


# --- The neural renderer (paper Sec. 3.1, training/models/renderer_unet.py) ---


@dataclass(frozen=True)
class RendererNetConfig:
    """``NeuralRenderer``'s constructor arguments. FLOPs and parameters of each preset are in
    docs/renderer.md (``avatar renderer-info`` prints them)."""

    levels: int = 5
    """Resolution levels (paper: 5)."""
    filters: int = 16
    """Channels at the first level, doubling per level (paper: 64; cpu 16, a multiple of the
    16-channel blocks onnxruntime's CPU convolutions use, docs/renderer.md)."""
    factor: int = 4
    """Spatial down-sampling per level (paper: "a scaling factor of 4 (instead of 2)": we read
    it as the pooling factor, since channel growth is separately "64 filters (instead of 32)"
    and a U-Net's conventional factor 2 is its pooling; at 256^2 five levels end at 1x1)."""
    max_filters: int = 0
    """Cap of the per-level width (0: none)."""
    head: str = "weights"
    """"weights": the paper's alpha/beta/gamma head; "direct": the ablation without the explicit
    beta weighting (the net predicts the foreground colour itself)."""
    border_sigma: float = 1.0
    """Gaussian sigma in pixels of the smoothing of I_orig at the head's border."""
    space_to_depth: int = 1
    """1, or the block size of the pixel unshuffle before the first level (``UNet``): the
    lighter quality tiers (docs/performance.md)."""


@dataclass(frozen=True)
class RendererTrainConfig:
    """One neural-renderer run (paper Sec. 3.1: losses, weights, ramp, optimizer, batch)."""

    net: RendererNetConfig = field(default_factory=RendererNetConfig)
    steps: int = 6500
    """Optimizer steps (paper: 30 epochs, ~93k iterations; the cpu preset stops 500 steps
    after the ramp of w_bin and w_adv ends: what 2 cores allow for a run and two ablations in
    one session, see docs/renderer.md)."""
    batch: int = 4
    """Frames per batch (paper: 4)."""
    lr: float = 1e-4
    """Adam learning rate (paper: 1e-4, default betas)."""
    gamma: float = 0.95
    """Exponential schedule factor (paper: 0.95), applied every ``decay_every`` steps (the
    paper's per-epoch step is ~3100 iterations)."""
    decay_every: int = 1000
    disc_lr: float = 1e-4
    """Adam learning rate of the patch discriminator (betas 0.5, 0.999)."""
    disc_channels: tuple[int, ...] = (32, 64, 128)
    w_vgg: float = 1.0
    w_adv: float = 0.1
    w_pri: float = 0.1
    w_bin: float = 0.1
    w_reg: float = 0.001
    w_clear: float = 0.0
    """Weight of E_clear, the L1 of F off the dilated raster mask (ours; 0 is the paper's loss,
    and what a run saved before the field means). The cpu preset uses 0.1."""
    ramp_start: int = 5000
    """w_bin and w_adv are 0 before this step (paper: 5000) ..."""
    ramp_end: int = 6000
    """... and reach their value here (paper: 6000)."""
    erode_px: int = 3
    """Radius of the erosion of the raster mask for E_pri, in pixels at 256^2 (scaled)."""
    dilate_px: int = 12
    """Radius of the dilation; must exceed how far hair reaches past the mesh (9 px at 256^2)."""
    aug_scale: float = 0.1
    """Random scale in [1 - s, 1 + s] ..."""
    aug_rotate_deg: float = 8.0
    """... rotation in +-deg ..."""
    aug_translate: float = 0.08
    """... and translation in +- this fraction of the frame (paper: random scale, rotation and
    translation)."""
    vgg_weights: str = ""
    """A torchvision VGG-16 weights file for E_vgg; empty: the pyramid SSIM + L1 substitute."""
    holdout_camera: str = ""
    """A capture camera kept out of training (for real captures with no extra view)."""
    val_frames: int = 48
    """Validation frames scored at every checkpoint (spread over the cameras)."""
    log_every: int = 50
    checkpoint_every: int = 500
    seed: int = 0
    autocast_bf16: bool = True
    """bf16 autocast + channels_last: about half the step time with AMX. Used only where the
    CPU has AMX (``step_loop.use_bf16``): on an AVX2-only EPYC a step took 5.5 s under bf16
    against 0.69 s in fp32."""


RENDERER_PRESETS: dict[str, RendererTrainConfig] = {
    "paper": RendererTrainConfig(net=RendererNetConfig(filters=64), steps=93000, decay_every=3100,
                                 disc_channels=(64, 128, 256)),
    "cpu": RendererTrainConfig(w_clear=0.1),
    "tiny": RendererTrainConfig(
        net=RendererNetConfig(levels=3, filters=4, factor=2), steps=2, batch=2, w_clear=0.1,
        disc_channels=(4, 8), ramp_start=0, ramp_end=1, val_frames=4, log_every=1,
        checkpoint_every=1, autocast_bf16=False,
    ),
}

#: The paper's ablations (Fig. 8), each a change of the run config with the same budget.
RENDERER_ABLATIONS: dict[str, dict[str, Any]] = {
    "no-mask-reg": {"w_pri": 0.0, "w_bin": 0.0, "w_clear": 0.0},
    "direct": {"net": {"head": "direct"}},
}


def renderer_preset(name: str, *, ablation: str = "", **overrides: Any) -> RendererTrainConfig:
    """The renderer preset ``name``, with an ablation (``RENDERER_ABLATIONS``) and top-level
    overrides applied."""
    config = _preset(RENDERER_PRESETS, "renderer", name, overrides)
    if ablation:
        if ablation not in RENDERER_ABLATIONS:
            raise KeyError(f"unknown renderer ablation {ablation!r}; choose one of "
                           f"{', '.join(RENDERER_ABLATIONS)}")
        change = dict(RENDERER_ABLATIONS[ablation])
        if "net" in change:
            change["net"] = replace(config.net, **change["net"])
        config = replace(config, **change)
    return config
