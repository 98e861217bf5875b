"""Inference fast path: BN folding exactness, FastPredictor in float32 and bfloat16."""
import numpy as np
import pytest
import torch

from singleshot6d.pose.decode import decode
from singleshot6d.model import YoloPose, save_darknet_weights
from singleshot6d.core.hardware import FAKE_ENV
from singleshot6d.model.fast import FastPredictor, fold_batchnorm, resolve_dtype


def he_init(model, seed):
    """Weights drawn like the reference fixtures' generator (He-normal convs, BN statistics near
    identity, head gain 2): activations of realistic size through all 23 layers, unlike PyTorch's
    default init whose outputs shrink to ~0.05."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for layer in model.darknet_layers():
            conv = layer if isinstance(layer, torch.nn.Conv2d) else layer.conv
            fan_in = conv.weight[0].numel()
            gain = 2.0 if conv is model.head else 2.0 ** 0.5
            conv.weight.copy_(torch.randn(conv.weight.shape, generator=g) * gain / fan_in ** 0.5)
            if conv is model.head:
                conv.bias.uniform_(-0.5, 0.5, generator=g)
            else:
                layer.bn.bias.uniform_(-0.1, 0.1, generator=g)
                layer.bn.weight.uniform_(0.8, 1.2, generator=g)
                layer.bn.running_mean.uniform_(-0.1, 0.1, generator=g)
                layer.bn.running_var.uniform_(0.8, 1.25, generator=g)
    return model


def decoded_points(raw):
    """Per image: (cell, (9,2) px points) of the best detection, by the pipeline's decode (3×3 averaging)."""
    dets = [found[0] for found in decode(raw, num_classes=1, num_anchors=1, image_size=(640, 480))]
    return [d.cell for d in dets], torch.from_numpy(np.stack([d.points for d in dets]))


def images(shape, seed=1):
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed))


def test_fold_batchnorm_is_exact_and_leaves_the_model_alone():
    model = he_init(YoloPose(num_classes=13, num_anchors=5, width=0.125), 0)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    folded = fold_batchnorm(model)
    assert model.training and not folded.training
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules()) == 22
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())
    x = images((2, 3, 96, 128))
    with torch.no_grad():
        ref = model.eval()(x)
        y = folded(x)
    assert ref.abs().max() > 1.0  # realistic magnitudes, so the tolerance means something
    torch.testing.assert_close(y, ref, rtol=0, atol=1e-5)
    with pytest.raises(TypeError, match="BatchNorm"):
        save_darknet_weights(folded, "/nonexistent/never-written.weights")


@pytest.mark.parametrize("jit", [True, False])
def test_fast_predictor_float32_matches_eager(jit):
    model = he_init(YoloPose(width=0.125), 1).eval()
    predictor = FastPredictor(model, "cpu", dtype="float32", jit=jit)
    assert predictor.dtype == torch.float32
    for shape in [(1, 3, 64, 64), (3, 3, 96, 160)]:  # a second shape after tracing at the first
        x = images(shape)
        with torch.no_grad():
            ref = model(x)
        y = predictor(x.numpy())
        assert y.dtype == torch.float32 and y.device.type == "cpu" and y.is_contiguous()
        torch.testing.assert_close(y, ref, rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="multiples of 32"):
        predictor(images((1, 3, 70, 64)))


def test_fast_predictor_bfloat16_points_within_half_a_pixel():
    """bf16 (8-bit mantissa) through 23 layers moves the raw outputs by ~1 %. Decoded at 416 (S = 13,
    one cell = 49 px of a 640-px image) with the pipeline's 3×3 averaging, the best cell is the same
    and its points stay within 0.5 px of float32 on average (measured 0.40 mean / 0.71 max on this
    random network). dtype="float32" is the exact fast path."""
    model = he_init(YoloPose(width=0.25), 2).eval()
    x = images((2, 3, 416, 416))
    with torch.no_grad():
        ref = model(x)
    y = FastPredictor(model, "cpu", dtype="bfloat16")(x)
    assert y.dtype == torch.float32
    cell_ref, pts_ref = decoded_points(ref)
    cell, pts = decoded_points(y)
    assert cell == cell_ref
    dist = (pts - pts_ref).norm(dim=-1)
    assert dist.mean() < 0.5 and dist.max() < 1.5, dist
    assert (y - ref).abs().max() > 1e-4  # it really ran in reduced precision


@pytest.mark.parametrize("kind, expected", [("amx", torch.bfloat16), ("avx2", torch.float32)])
def test_resolve_dtype(monkeypatch, kind, expected):
    """auto follows the one hardware probe: bf16 on a CPU with native bf16, float32 where it is emulated."""
    monkeypatch.setenv(FAKE_ENV, kind)
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert resolve_dtype(cpu, "auto") == expected
    assert resolve_dtype(cuda, "auto") == torch.float16
    assert resolve_dtype(cpu, "fp32") == torch.float32 and resolve_dtype(cpu, torch.bfloat16) == torch.bfloat16
    with pytest.raises(ValueError, match="dtype"):
        resolve_dtype(cpu, "int8")
