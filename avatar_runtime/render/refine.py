"""The refine stage: the neural renderer's ONNX graph on raster frames -> RGBA with its matte.

The exported graph (``exporters/renderer.py``, bundle role ``renderer_unet``) takes the raster's
RGBA as float NCHW in [0, 1] (alpha = the binary mask) and gives RGBA in [0, 1]: colour =
(alpha I_orig + beta I_corr) / max(F, eps), A = F (paper Sec. 3.1), ready to lay over any
background. ``Refiner`` does the layout and dtype conversions around it, so the stage is uint8
(N, H, W, 4) in, uint8 (N, H, W, 4) out, like the rasterizer and the encoders.

The graph up-samples by a constant factor, so frame sizes must be multiples of the model's
``size_multiple`` (its metadata; 256 for five levels of factor 4).
"""

from __future__ import annotations

import numpy as np

from avatar_runtime.bundle.onnx_model import OnnxModel
from avatar_runtime.errors import OnnxModelError, RenderError

ROLE = "renderer_unet"


class Refiner:
    """Runs the renderer model on batches of raster frames (thread-safe, like ``OnnxModel``).

    Args:
        model: the ``renderer_unet`` session.

    Raises:
        OnnxModelError: the model is not an exported renderer (role, ``i_orig`` / ``rgba``,
            ``size_multiple`` metadata).
    """

    def __init__(self, model: OnnxModel) -> None:
        meta = model.metadata
        if meta.get("role") != ROLE or "i_orig" not in model.inputs or "rgba" not in model.outputs:
            raise OnnxModelError(f"{model.label} is not a {ROLE} model (role "
                                 f"{meta.get('role')!r}, inputs {list(model.inputs)})",
                                 path=model.label)
        try:
            self.size_multiple = int(meta["size_multiple"])
        except (KeyError, ValueError) as exc:
            raise OnnxModelError(f"{model.label} has no size_multiple metadata; export it again "
                                 "with python -m exporters renderer", path=model.label) from exc
        self.model = model

    def __call__(self, raster: np.ndarray) -> np.ndarray:
        """(N, H, W, 4) uint8 raster RGBA -> (N, H, W, 4) uint8 refined RGBA (A = the matte).

        Raises:
            RenderError: not uint8 RGBA frames, or a size that is not a multiple of
                ``size_multiple``.
        """
        raster = np.asarray(raster)
        if raster.dtype != np.uint8 or raster.ndim != 4 or raster.shape[3] != 4:
            raise RenderError(f"the refiner takes (N, H, W, 4) uint8 frames, got "
                              f"{raster.shape} {raster.dtype}")
        n, h, w, _ = raster.shape
        if n < 1 or h % self.size_multiple or w % self.size_multiple:
            raise RenderError(f"the refiner needs N >= 1 frames whose sides are multiples of "
                              f"{self.size_multiple}, got {n} frames of {w}x{h}")
        x = np.ascontiguousarray(raster.transpose(0, 3, 1, 2), dtype=np.float32)
        x *= 1.0 / 255.0
        out = self.model(i_orig=x)["rgba"]
        return (np.clip(out.transpose(0, 2, 3, 1), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
