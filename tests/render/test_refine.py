"""The runtime's refine stage runs an exported renderer on uint8 raster frames."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from avatar_runtime.bundle.onnx_model import OnnxModel  # noqa: E402
from avatar_runtime.errors import OnnxModelError, RenderError  # noqa: E402
from avatar_runtime.render.refine import Refiner  # noqa: E402


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from exporters.renderer import export_renderer
    from training.models.renderer_unet import NeuralRenderer

    torch.manual_seed(0)
    model = NeuralRenderer(levels=3, filters=4, factor=2).eval()
    path, _ = export_renderer(model, tmp_path_factory.mktemp("refine"), size=32)
    return model, path


def _frames(n: int, size: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    rgba = rng.integers(0, 256, (n, size, size, 4), dtype=np.uint8)
    rgba[..., 3] = np.where(rgba[..., 3] > 100, 255, 0)  # the raster's binary mask
    rgba[..., :3] *= (rgba[..., 3:] > 0).astype(np.uint8)
    return rgba


def test_refiner_matches_the_torch_model(exported) -> None:
    from training.models.renderer_unet import rgba

    model, path = exported
    refine = Refiner(OnnxModel(path))
    assert refine.size_multiple == 4
    frames = _frames(3, 32)
    got = refine(frames)
    assert got.shape == (3, 32, 32, 4) and got.dtype == np.uint8
    with torch.no_grad():
        ref = rgba(model(torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0))
    ref = (ref.permute(0, 2, 3, 1).numpy() * 255).round()
    assert np.abs(got.astype(np.float64) - ref).max() <= 1.0
    assert refine(frames[:1]).shape == (1, 32, 32, 4)
    assert refine(_frames(1, 40)).shape == (1, 40, 40, 4)  # any multiple of size_multiple


def test_refiner_refuses_bad_frames_and_models(exported, tmp_path) -> None:
    _, path = exported
    refine = Refiner(OnnxModel(path))
    with pytest.raises(RenderError, match="uint8"):
        refine(_frames(1, 32).astype(np.float32))
    with pytest.raises(RenderError, match="uint8"):
        refine(_frames(1, 32)[..., :3])
    with pytest.raises(RenderError, match="multiples of 4"):
        refine(_frames(1, 30))
    with pytest.raises(RenderError, match="N >= 1"):
        refine(_frames(1, 32)[:0])
    from exporters.onnx_export import export_onnx

    other = export_onnx(torch.nn.Identity(), [torch.zeros(1, 4)], tmp_path / "id.onnx",
                        input_names=["i_orig"], output_names=["rgba"], dynamic_axes={},
                        role="face_mouth_decoder")
    with pytest.raises(OnnxModelError, match="not a renderer_unet model"):
        Refiner(OnnxModel(other))
