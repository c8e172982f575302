"""The neural renderer (paper Sec. 3.1): outputs, composite, losses, schedule, training, export."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from training.configs import RENDERER_PRESETS, renderer_preset
from training.models.renderer_unet import (
    BorderSmooth,
    NeuralRenderer,
    composite,
    foreground,
    parameter_count,
    renderer_flops,
    rgba,
)
from training.render_losses import (
    PyramidSSIM,
    VGGPerceptual,
    background_clear,
    binarization,
    eroded_dilated,
    mask_prior,
    perceptual_loss,
    ramped,
    ssim,
)


def _tiny(head: str = "weights") -> NeuralRenderer:
    torch.manual_seed(0)
    return NeuralRenderer(levels=3, filters=4, factor=2, head=head).eval()


def _raster(n: int = 2, size: int = 32, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(n, 3, size, size, generator=g)
    yy, xx = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    mask = (((yy - size / 2) ** 2 + (xx - size / 2) ** 2) < (size / 3) ** 2).float()
    return torch.cat([rgb * mask, mask.expand(n, 1, size, size)], 1)


@pytest.mark.parametrize("head", ["weights", "direct"])
def test_softmax_weights_sum_to_one(head) -> None:
    out = _tiny(head)(_raster())
    total = out["alpha"] + out["beta"] + out["gamma"]
    torch.testing.assert_close(total, torch.ones_like(total), atol=1e-6, rtol=0)
    for k in ("alpha", "beta", "gamma", "i_corr"):
        assert out[k].min() >= 0 and out[k].max() <= 1
    assert out["i_corr_raw"].min() >= -1 and out["i_corr_raw"].max() <= 1
    if head == "direct":
        assert out["beta"].abs().max() == 0  # no separate corrective weight


def test_channel_softmax_and_both_upsampling_paths() -> None:
    from training.models.renderer_unet import channel_softmax

    y = torch.randn(2, 3, 5, 7) * 10
    torch.testing.assert_close(channel_softmax(y), torch.softmax(y, 1))
    model = _tiny()
    x = _raster(1, 32)
    even = model(x)["alpha"]
    # A size that is not a multiple of factor^(levels-1) resizes to the skips' sizes ...
    assert model(_raster(1, 30))["alpha"].shape == (1, 1, 30, 30)
    # ... and on a multiple the constant-factor path is that same nearest resize.
    import torch.nn.functional as F

    real = F.interpolate
    try:
        F.interpolate = lambda t, size=None, scale_factor=None, mode="nearest": real(
            t, size=tuple(int(s * scale_factor) for s in t.shape[-2:]) if size is None else size,
            mode=mode)
        torch.testing.assert_close(model(x)["alpha"], even)
    finally:
        F.interpolate = real


def test_composite_and_rgba_match_a_numpy_reference() -> None:
    x, plate = _raster(), torch.rand(2, 3, 32, 32)
    out = _tiny()(x)
    n = {k: v.detach().numpy().astype(np.float64) for k, v in out.items()}
    ref_out = n["alpha"] * n["i_in"] + n["beta"] * n["i_corr"] + n["gamma"] * plate.numpy()
    np.testing.assert_allclose(composite(out, plate).detach().numpy(), ref_out, atol=1e-6)
    f = n["alpha"] + n["beta"]
    colour = (n["alpha"] * n["i_in"] + n["beta"] * n["i_corr"]) / np.maximum(f, 1e-4)
    got = rgba(out).detach().numpy()
    np.testing.assert_allclose(got[:, :3], np.clip(colour, 0, 1), atol=1e-5)
    np.testing.assert_allclose(got[:, 3:], f, atol=1e-6)
    np.testing.assert_allclose(foreground(out).detach().numpy(), f, atol=1e-6)
    # The RGBA laid over the plate is the paper's I_out: "ready for any background".
    over = got[:, :3] * got[:, 3:] + plate.numpy() * (1 - got[:, 3:])
    np.testing.assert_allclose(over, ref_out, atol=1e-5)


def test_the_network_input_is_the_raster_smoothed_only_at_the_border() -> None:
    x = _raster(1, 48)
    smoothed = BorderSmooth(1.0)(x)
    mask = x[:, 3:4]
    inner = eroded_dilated(mask, 4, 4)[0]
    outer = 1.0 - eroded_dilated(mask, 4, 4)[1]
    torch.testing.assert_close(smoothed * inner, x[:, :3] * inner)  # inside: unchanged
    assert (smoothed * outer).abs().max() == 0  # far outside: background stays black
    band = eroded_dilated(mask, 1, 1)[1] - eroded_dilated(mask, 1, 1)[0]
    assert ((smoothed - x[:, :3]).abs() * band).sum() > 0  # at the border: blurred


def test_loss_weight_schedule_follows_the_paper() -> None:
    c = RENDERER_PRESETS["cpu"]
    assert (c.w_vgg, c.w_adv, c.w_pri, c.w_bin, c.w_reg) == (1.0, 0.1, 0.1, 0.1, 0.001)
    assert c.w_clear == 0.1 and RENDERER_PRESETS["paper"].w_clear == 0.0  # E_clear is ours
    assert (c.ramp_start, c.ramp_end, c.lr, c.gamma, c.batch) == (5000, 6000, 1e-4, 0.95, 4)
    assert RENDERER_PRESETS["paper"].net.filters == 64 and RENDERER_PRESETS["paper"].net.levels == 5
    assert [ramped(s, 0.1, 5000, 6000) for s in (0, 4999, 5000)] == [0.0, 0.0, 0.0]
    assert ramped(5500, 0.1, 5000, 6000) == pytest.approx(0.05)
    assert ramped(6000, 0.1, 5000, 6000) == ramped(90000, 0.1, 5000, 6000) == 0.1


def test_mask_losses() -> None:
    mask = _raster(1, 32)[:, 3:4]
    m_e, m_d = eroded_dilated(mask, 2, 4)
    assert m_e.sum() < mask.sum() < m_d.sum() and ((m_e <= mask) & (mask <= m_d)).all()
    assert mask_prior(mask, m_e, m_d) == 0  # the raster mask itself satisfies the prior
    assert mask_prior(torch.zeros_like(mask), m_e, m_d) > 0
    assert mask_prior(torch.ones_like(mask), m_e, m_d) > 0
    assert binarization(mask) == 0
    assert binarization(torch.full_like(mask, 0.5)) == pytest.approx(0.5)
    assert binarization(torch.full_like(mask, 0.2)) == pytest.approx(0.2)
    assert binarization(torch.full_like(mask, 0.9)) == pytest.approx(0.1)
    off = float((1 - m_d).mean())
    assert background_clear(mask, m_d) == 0 and off > 0
    assert background_clear(torch.full_like(mask, 0.05), m_d) == pytest.approx(0.05 * off)
    # its pull on a faint haze is the same as on a strong one; the prior's square fades with F
    grads = []
    for level in (0.01, 0.3):
        f = torch.full_like(mask, level).requires_grad_()
        background_clear(f, m_d).backward()
        outside = (1 - m_d).bool()
        grads.append(f.grad[outside].mean().item())
        f.grad = None
        mask_prior(f, m_e, m_d).backward()
        grads.append(f.grad[outside].mean().item())
    assert grads[0] == pytest.approx(grads[2]) and grads[1] < grads[3] / 10


def test_perceptual_substitute_and_configured_vgg(tmp_path) -> None:
    a, b = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
    assert ssim(a, a) == pytest.approx(1.0, abs=1e-5) and ssim(a, b) < 0.2
    sub = perceptual_loss(None)
    assert isinstance(sub, PyramidSSIM) and sub.name == "pyramid-ssim-l1"
    assert sub(a, a) == pytest.approx(0.0, abs=1e-5) and sub(a, b) > 0.3
    from torch import nn

    layers, cin = [], 3  # a torchvision-layout file (random weights; the layout is the point)
    for v in (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512):
        if v == "M":
            layers.append(nn.MaxPool2d(2))
        else:
            layers += [nn.Conv2d(cin, v, 3, padding=1), nn.ReLU()]
            cin = v
    state = {f"features.{k}": v for k, v in nn.Sequential(*layers).state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(2, 2)
    torch.save(state, tmp_path / "vgg16.pth")
    vgg = perceptual_loss(tmp_path / "vgg16.pth")
    assert isinstance(vgg, VGGPerceptual) and vgg.name == "vgg16"
    assert vgg(a, a) == 0 and vgg(a, b) > 0
    with pytest.raises(FileNotFoundError, match="VGG-16 weights"):
        VGGPerceptual(tmp_path / "missing.pth")


def test_profiles_count_flops_and_parameters() -> None:
    cpu = NeuralRenderer(**vars(RENDERER_PRESETS["cpu"].net))
    paper = NeuralRenderer(**vars(RENDERER_PRESETS["paper"].net))
    # DESIGN.md sizes the cpu refiner at 2-3 GFLOP per 256^2 frame; issue 7 aimed at <= 2, but
    # 16 filters (2.53) measured faster than 12 (1.43) on this CPU (docs/renderer.md)
    assert renderer_flops(cpu, 256) <= 3e9
    assert renderer_flops(paper, 256) == pytest.approx(39.6e9, rel=0.01)  # FEASIBILITY.md
    assert parameter_count(paper) == pytest.approx(34.5e6, rel=0.01)
    assert renderer_flops(cpu, 512) == pytest.approx(4 * renderer_flops(cpu, 256), rel=0.01)


def test_ablation_presets() -> None:
    assert renderer_preset("cpu", ablation="direct").net.head == "direct"
    c = renderer_preset("cpu", ablation="no-mask-reg")
    assert (c.w_pri, c.w_bin, c.w_clear, c.steps) == (0.0, 0.0, 0.0, RENDERER_PRESETS["cpu"].steps)
    with pytest.raises(KeyError, match="unknown renderer ablation"):
        renderer_preset("cpu", ablation="nope")
    with pytest.raises(ValueError, match="unknown renderer head"):
        NeuralRenderer(levels=3, filters=4, factor=2, head="nope")


@pytest.mark.parametrize("with_plate", [False, True])
@pytest.mark.parametrize("head", ["weights", "direct"])
def test_export_parity(tmp_path, head, with_plate) -> None:
    import onnx

    from avatar_runtime.bundle.onnx_model import OnnxModel
    from exporters.onnx_export import ExportError, metadata_props
    from exporters.renderer import export_renderer

    model = _tiny(head)
    path, report = export_renderer(model, tmp_path, size=32, with_plate=with_plate)
    assert report.max_abs_error <= 1e-4
    ops = {n.op_type for n in onnx.load(str(path)).graph.node}
    assert {"Exp", "Tanh", "Div"} <= ops  # the head and composite are in the graph
    assert "Softmax" not in ops  # written as elementwise ops (faster in onnxruntime)
    assert metadata_props(path)["size_multiple"] == "4"
    with pytest.raises(ExportError, match="multiples of 4"):
        export_renderer(model, tmp_path / "odd", size=30)
    x, plate = _raster(2, 40), torch.rand(2, 3, 40, 40)  # another multiple: H, W are symbolic
    feeds = {"i_orig": x.numpy()} | ({"i_backg": plate.numpy()} if with_plate else {})
    got = OnnxModel(path)(**feeds)
    with torch.no_grad():
        out = model(x)
    np.testing.assert_allclose(got["rgba"], rgba(out).numpy(), atol=1e-4)
    if with_plate:
        np.testing.assert_allclose(got["i_out"], composite(out, plate).numpy(), atol=1e-4)


@pytest.fixture(scope="module")
def tiny_pairs(synth_tiny, tmp_path_factory):
    """Face artifacts from a 3-step tiny face run, then the render pairs of the tiny dataset."""
    from training.cli import main

    root = tmp_path_factory.mktemp("renderer")
    face_run, face = root / "face-run", root / "face"
    assert main(["train-face", "--data", str(synth_tiny), "--out", str(face_run), "--config",
                 "tiny", "--steps", "3", "--no-progress"]) == 0
    assert main(["face-artifacts", "--data", str(synth_tiny), "--run", str(face_run),
                 "--out", str(face)]) == 0
    pairs = root / "pairs"
    assert main(["render-pairs", "--data", str(synth_tiny), "--face", str(face), "--out",
                 str(pairs), "--no-progress"]) == 0
    return synth_tiny, pairs


@pytest.mark.gl
def test_render_pairs_are_the_raster_of_the_face_model(tiny_pairs) -> None:
    from training.data.dataset import CaptureDataset
    from training.data.render_pairs import heldout_view

    data, pairs = tiny_pairs
    ds = CaptureDataset(data)
    doc = json.loads((pairs / "pairs.json").read_text())
    assert doc["data_hash"] == ds.content_hash and doc["takes"] == {"take1": 75}
    iorig = np.load(pairs / "take1" / "iorig_cam1.npy")
    assert iorig.shape == (75, 96, 96, 4) and set(np.unique(iorig[..., 3])) == {0, 255}
    true = ds.take("take1").masks("cam1")
    # The raster mask is the ground-truth mask minus what the mesh lacks (hair strands).
    assert (iorig[..., 3] > 0).sum() <= true.sum()
    assert ((iorig[..., 3] > 0) & true).sum() / (iorig[..., 3] > 0).sum() > 0.97
    held = heldout_view(pairs)
    assert held["iorig"].shape == (25, 96, 96, 4) and held["frames"].shape == (25, 96, 96, 3)
    assert held["masks"].any() and held["plate"].shape == (96, 96, 3)
    front = np.load(pairs / "take1" / "iorig_cam1.npy")[:25, ..., 3]
    assert (front != held["iorig"][..., 3]).mean() > 0.01  # another view


@pytest.mark.gl
def test_tiny_profile_trains_two_steps_resumes_and_exports(tiny_pairs, tmp_path, capsys) -> None:
    from exporters.__main__ import main as export_main
    from training.checkpoints import load_checkpoint
    from training.cli import main
    from training.train_renderer import load_renderer

    data, pairs = tiny_pairs
    run, direct, out = tmp_path / "run", tmp_path / "direct", tmp_path / "art"
    args = ["train-renderer", "--data", str(data), "--pairs", str(pairs), "--config", "tiny",
            "--no-progress"]
    assert main([*args, "--out", str(run)]) == 0
    assert "val PSNR" in capsys.readouterr().out
    _, meta, _ = load_checkpoint(run, "last")
    assert meta["step"] == 2 and meta["perceptual"] == "pyramid-ssim-l1" and meta["size"] == 96
    assert len(meta["history"]["step"]) == 2 and meta["history"]["adv_d"][-1] > 0
    assert meta["history"]["clear"][-1] >= 0 and 0 <= meta["val_history"]["haze"][-1] <= 1
    assert (run / "losses.png").is_file() and (run / "validation.png").is_file()
    assert main([*args, "--out", str(run), "--steps", "3"]) == 0  # resumes from step 2
    assert load_checkpoint(run, "last")[1]["step"] == 3
    assert main([*args, "--out", str(direct), "--ablation", "direct"]) == 0
    assert main(["renderer-artifacts", "--data", str(data), "--pairs", str(pairs), "--run",
                 str(run), "--ablation", f"direct={direct}", "--out", str(out), "--docs",
                 str(tmp_path / "docs")]) == 0
    evaluation = json.loads((out / "eval.json").read_text())
    for set_name in ("held-out frames", "held-out camera"):
        assert set(evaluation["results"][set_name]) == {"raster", "ours", "direct"}
        assert evaluation["results"][set_name]["raster"]["iou"] > 0.5
    model, _ = load_renderer(out, "renderer")
    from training.renderer_artifacts import FP16_TOLERANCE

    weights, art, _ = load_checkpoint(out, "renderer")
    assert not any(k.startswith("disc.") for k in weights)
    half = art["fp16_max_abs_error"] <= FP16_TOLERANCE
    assert art["weights_dtype"] == ("float16" if half else "float32")
    assert {v.dtype for v in weights.values()} == {torch.float16 if half else torch.float32}
    assert art["parameters"] == parameter_count(model) and "eval" in art
    assert (tmp_path / "docs" / "fig4.jpg").is_file()
    assert (tmp_path / "docs" / "ablation_mattes.jpg").is_file()
    assert export_main(["renderer", "--artifacts", str(out), "--out", str(tmp_path / "onnx")]) == 0
    assert "parity max abs error" in capsys.readouterr().out
    assert parameter_count(model) > 0


@pytest.mark.gl
def test_train_refuses_pairs_of_another_dataset(tiny_pairs, tmp_path) -> None:
    from training.cli import main

    data, pairs = tiny_pairs
    doc = json.loads((pairs / "pairs.json").read_text())
    other = tmp_path / "pairs"
    other.mkdir()
    (other / "pairs.json").write_text(json.dumps({**doc, "data_hash": "0" * 64}))
    assert main(["train-renderer", "--data", str(data), "--pairs", str(other), "--out",
                 str(tmp_path / "run"), "--config", "tiny", "--no-progress"]) == 1


@pytest.mark.gl
def test_render_pairs_older_than_the_colour_calibration_are_refused(tiny_pairs, tmp_path,
                                                                    capsys) -> None:
    from training.cli import main

    data, pairs = tiny_pairs
    doc = json.loads((pairs / "pairs.json").read_text())
    assert set(doc["colour"]["mean_gains"]["take1"]) == set(doc["cameras"])
    assert (pairs / "take1" / f"gains_{doc['colour']['reference']}.npy").is_file()
    other = tmp_path / "pairs"
    shutil.copytree(pairs, other)
    old = {k: v for k, v in doc.items() if k != "colour"}
    (other / "pairs.json").write_text(json.dumps({**old, "format": "avatar-render-pairs/1"}))
    args = ["train-renderer", "--data", str(data), "--pairs", str(other), "--out",
            str(tmp_path / "run"), "--config", "tiny", "--no-progress"]
    assert main(args) == 1
    assert "'avatar-render-pairs/1'" in capsys.readouterr().err
    (other / "pairs.json").write_text(json.dumps(doc))
    (other / "take1" / f"gains_{doc['cameras'][0]}.npy").unlink()
    assert main(args) == 1
    assert "its gains or its plate ratios are missing" in capsys.readouterr().err
    shutil.copy(pairs / "take1" / f"gains_{doc['cameras'][0]}.npy", other / "take1")
    (other / "take1" / f"plate_{doc['cameras'][0]}.npy").unlink()
    assert main(args) == 1
    assert "plate ratios are missing" in capsys.readouterr().err


@pytest.mark.gl
def test_each_plate_is_read_at_its_frames_exposure(tiny_pairs, tmp_path) -> None:
    from training.data.colour_gains import calibrate
    from training.data.dataset import CaptureDataset
    from training.data.render_pairs import RenderPairs

    data, pairs = tiny_pairs
    ds = CaptureDataset(data)
    cam = list(ds.cameras)[0]
    ratios = np.load(pairs / "take1" / f"plate_{cam}.npy")
    assert ratios.shape == (75, 3) and ratios.dtype == np.float32 and (ratios > 0).all()
    other = tmp_path / "pairs"
    shutil.copytree(pairs, other)
    scaled = ratios.copy()
    scaled[10] *= np.float32(0.5)  # frame 10 of take1 shot at half the plate's exposure
    np.save(other / "take1" / f"plate_{cam}.npy", scaled)
    read = [RenderPairs(p, ds, [("take1", slice(0, 75))], [cam]) for p in (pairs, other)]
    gains = read[0].sources[0][6]
    for rp, r in zip(read, (ratios, scaled), strict=True):
        want = calibrate(ds.background(cam)[None], gains[10:11] / r[10:11])
        assert np.array_equal(rp.get([10])[2], want)
    assert read[1].get([10])[2].mean() < 0.6 * read[0].get([10])[2].mean()
    assert np.array_equal(read[0].get([11])[2], read[1].get([11])[2])


@pytest.mark.gl
def test_resume_continues_exactly(tiny_pairs, tmp_path) -> None:
    from training.checkpoints import load_checkpoint
    from training.train_renderer import train_renderer

    data, pairs = tiny_pairs
    config = renderer_preset("tiny", steps=3)
    train_renderer(data, pairs, tmp_path / "whole", config, progress=False)
    train_renderer(data, pairs, tmp_path / "cut", renderer_preset("tiny", steps=1),
                   progress=False)
    train_renderer(data, pairs, tmp_path / "cut", config, progress=False)
    a, meta_a, _ = load_checkpoint(tmp_path / "whole", "last")
    b, meta_b, _ = load_checkpoint(tmp_path / "cut", "last")
    assert meta_a["step"] == meta_b["step"] == 3
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    with pytest.raises(ValueError, match="another config"):
        train_renderer(data, pairs, tmp_path / "cut", renderer_preset("tiny", lr=1.0),
                       progress=False)


@pytest.mark.gl
def test_the_best_validation_weights_are_kept(tiny_pairs, tmp_path, monkeypatch) -> None:
    from training import train_renderer as tr
    from training.checkpoints import load_checkpoint

    data, pairs = tiny_pairs
    scripted = iter([1.0, 3.0, 2.0, 0.0, -1.0])  # validation PSNR at steps 1, 2, 3, 4 and 5
    monkeypatch.setattr(tr.RendererTrainer, "validate",
                        lambda self: {"psnr": next(scripted), "iou": 0.5, "haze": 0.0})
    run = tmp_path / "run"
    tr.train_renderer(data, pairs, run, renderer_preset("tiny", steps=4), progress=False)
    best, meta, _ = load_checkpoint(run, tr.BEST)
    assert meta["step"] == 2 and meta["metrics"]["psnr"] == 3.0
    assert not any(k.startswith("disc.") for k in best)
    monkeypatch.undo()
    tr.train_renderer(data, pairs, tmp_path / "two", renderer_preset("tiny", steps=2),
                      progress=False)  # fmt: skip
    two = load_checkpoint(tmp_path / "two", "last")[0]
    last = load_checkpoint(run, "last")[0]
    for k in best:
        torch.testing.assert_close(best[k], two[k], rtol=0, atol=0, msg=k)
    assert any(not torch.equal(best[k], last[k]) for k in best)
    # a run saved before ``best`` was kept: the resumed weights are the first candidate
    for f in run.glob(f"{tr.BEST}.*"):
        f.unlink()
    monkeypatch.setattr(tr.RendererTrainer, "validate",
                        lambda self: {"psnr": next(scripted), "iou": 0.5, "haze": 0.0})
    tr.train_renderer(data, pairs, run, renderer_preset("tiny", steps=5), progress=False)
    assert load_checkpoint(run, tr.BEST)[1]["step"] == 4  # its 0.0 beats step 5's -1.0


@pytest.mark.gl
@pytest.mark.parametrize("amx", [False, True])
def test_bf16_runs_only_where_the_cpu_has_amx(tiny_pairs, tmp_path, monkeypatch, amx) -> None:
    """A config asking for bf16 gets it on an AMX CPU only; elsewhere the run is fp32 (bf16
    emulated on AVX2 made a renderer step 8x slower) and its meta says so."""
    import training.step_loop
    from training.checkpoints import load_checkpoint
    from training.train_renderer import train_renderer

    monkeypatch.setattr(training.step_loop, "cpu_has_amx", lambda: amx)
    data, pairs = tiny_pairs
    metrics = train_renderer(data, pairs, tmp_path / "run",
                             renderer_preset("tiny", steps=1, autocast_bf16=True), progress=False)
    assert np.isfinite(metrics["psnr"])
    assert load_checkpoint(tmp_path / "run", "last")[1]["bf16"] is amx
    assert training.step_loop.use_bf16(False) is False
