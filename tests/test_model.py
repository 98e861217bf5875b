"""YoloPose: architecture, shapes, and parity with the released code's network (reference fixtures)."""
import hashlib
import json

import numpy as np
import pytest
import torch

from singleshot6d.model import (
    DarknetHeader,
    Reorg,
    YoloPose,
    load_darknet_floats,
    load_darknet_weights,
    save_darknet_weights,
    scale_channels,
)

VARIANTS = {"single": dict(num_classes=1, num_anchors=1), "multi": dict(num_classes=13, num_anchors=5)}


@pytest.fixture(scope="module")
def generator():
    """The seeded weights and inputs of the fixtures (tests/reference_generator.py)."""
    import reference_generator

    return reference_generator


def reference_weights(generator, variant, seed=0):
    """(flat float32 body, sha256 of the .weights file it makes) of the generated weights."""
    arrays = generator.make_weights(variant, seed)
    digest = hashlib.sha256(np.zeros(4, dtype="<i4").tobytes())  # the [0, 0, 0, 0] header
    for _, _, a in arrays:
        digest.update(np.ascontiguousarray(a, dtype="<f4").tobytes())
    return np.concatenate([a.reshape(-1) for _, _, a in arrays]), digest.hexdigest()


def reference_case(reference_dir, generator, name):
    """(meta, input, output) of ``forward/<name>``, after checking that the generator still makes the
    fixture's input (sha256): a changed numpy Generator stream must fail loudly, not compare noise."""
    folder = reference_dir / "forward" / name
    meta = json.loads((folder / "meta.json").read_text())
    x = generator.make_input(meta["seed"], meta["size"])
    digest = hashlib.sha256(x.tobytes()).hexdigest()
    assert digest == meta["input"]["sha256_of_tobytes"], (
        f"make_input({meta['seed']}, {meta['size']}) no longer reproduces the fixture input "
        f"(sha256 {digest}); numpy's random streams changed, the parity comparison would be meaningless")
    return meta, x, np.load(folder / "output.npy")


def assert_matches_reference(y, ref, meta):
    assert y.shape == ref.shape == tuple(meta["output"]["shape"])
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-4)
    # the best confidence cell (channel 18 of anchor 0) must be the same cell
    assert np.argmax(y[0, 18]) == np.argmax(ref[0, 18])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["single_s0_544", "multi_s0_416"])
def test_forward_matches_reference(reference_dir, generator, name):
    meta, x, ref = reference_case(reference_dir, generator, name)
    floats, digest = reference_weights(generator, meta["variant"], meta["seed"])
    assert digest == meta["weights"]["sha256"], (
        f"make_weights({meta['variant']!r}, {meta['seed']}) no longer reproduces the fixture weights "
        f"(sha256 {digest}); numpy's random streams changed")
    model = YoloPose(**VARIANTS[meta["variant"]]).eval()
    assert load_darknet_floats(model, floats) == 23
    with torch.no_grad():
        y = model(torch.from_numpy(x)).numpy()
    assert_matches_reference(y, ref, meta)


@pytest.mark.slow
def test_weights_file_round_trip_matches_reference(reference_dir, generator, tmp_path):
    """The generated .weights file, through load_darknet_weights, reproduces the reference output, and
    save_darknet_weights writes the same file back byte for byte."""
    meta, x, ref = reference_case(reference_dir, generator, "single_s0_416")
    path = tmp_path / "single_s0.weights"
    assert generator.write_weights(path, generator.make_weights("single", 0)) == meta["weights"]["bytes"]
    assert generator.sha256_file(path) == meta["weights"]["sha256"], "numpy's random streams changed"
    model = YoloPose().eval()
    report = load_darknet_weights(model, path)
    assert report.complete and report.header == DarknetHeader(0, 0, 0, 0)
    with torch.no_grad():
        y = model(torch.from_numpy(x)).numpy()
    assert_matches_reference(y, ref, meta)
    path.unlink()
    out = tmp_path / "saved.weights"
    save_darknet_weights(model, out)
    assert generator.sha256_file(out) == meta["weights"]["sha256"]


@pytest.mark.parametrize("variant,count", [("single", 50_547_764), ("multi", 50_691_264)])
def test_parameter_count(variant, count):
    model = YoloPose(**VARIANTS[variant])
    assert sum(p.numel() for p in model.parameters()) == count
    assert len(model.darknet_layers()) == 23
    assert sum(isinstance(m, torch.nn.MaxPool2d) for m in model.modules()) == 5


@pytest.mark.parametrize("variant,channels", [("single", 20), ("multi", 160)])
@pytest.mark.parametrize("height,width", [(64, 64), (96, 160), (32, 32)])
def test_output_shape(variant, channels, height, width):
    model = YoloPose(**VARIANTS[variant], width=0.125).eval()
    with torch.no_grad():
        y = model(torch.rand(2, 3, height, width))
    assert y.shape == (2, channels, height // 32, width // 32)
    assert y.dtype == torch.float32
    assert model.num_outputs == channels and model.stride == 32
    assert (model.num_classes, model.num_anchors) == tuple(VARIANTS[variant].values())


@pytest.mark.parametrize("shape", [(1, 3, 100, 96), (1, 3, 96, 48), (1, 3, 16, 16), (1, 1, 64, 64), (3, 64, 64)])
def test_bad_input_shape_is_a_clear_error(shape):
    model = YoloPose(width=0.125)
    with pytest.raises(ValueError, match="YoloPose"):
        model(torch.rand(*shape))


def test_reorg_is_offset_major():
    """out[:, (dy·2 + dx)·C + c, i, j] == x[:, c, 2i + dy, 2j + dx] — not pixel_unshuffle's c·4 + dy·2 + dx."""
    c, h, w = 3, 4, 6
    x = torch.arange(2 * c * h * w, dtype=torch.float32).reshape(2, c, h, w)
    y = Reorg(2)(x)
    assert y.shape == (2, 4 * c, h // 2, w // 2)
    for dy in range(2):
        for dx in range(2):
            for ch in range(c):
                torch.testing.assert_close(y[:, (dy * 2 + dx) * c + ch], x[:, ch, dy::2, dx::2], rtol=0, atol=0)
    assert not torch.equal(y, torch.nn.functional.pixel_unshuffle(x, 2))


def test_width_scales_channels():
    assert [scale_channels(c, 0.125) for c in (32, 64, 1024)] == [4, 8, 128]
    assert scale_channels(32, 0.01) == 1 and scale_channels(64, 0.3) == 19
    model = YoloPose(width=0.25)
    outs = [layer.out_channels if isinstance(layer, torch.nn.Conv2d) else layer.conv.out_channels
            for layer in model.darknet_layers()]
    assert outs[:5] == [8, 16, 32, 16, 32] and outs[-3:] == [16, 256, 20]
    assert model.fuse.conv.in_channels == 4 * 16 + 256  # reorg(passthrough) + deep
    tiny = YoloPose(width=0.01).eval()  # every layer keeps at least one channel
    with torch.no_grad():
        assert tiny(torch.rand(1, 3, 64, 64)).shape == (1, 20, 2, 2)


def test_constructor_constants_reach_the_layers():
    model = YoloPose(width=0.125, bn_momentum=0.03, bn_eps=1e-5, leaky_slope=0.2)
    bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    acts = [m for m in model.modules() if isinstance(m, torch.nn.LeakyReLU)]
    assert len(bns) == len(acts) == 22
    assert all(b.momentum == 0.03 and b.eps == 1e-5 for b in bns)
    assert all(a.negative_slope == 0.2 for a in acts)
    default = YoloPose(width=0.125)
    assert all(b.eps == 1e-4 and b.momentum == 0.1 for b in default.modules() if isinstance(b, torch.nn.BatchNorm2d))
    assert all(a.negative_slope == 0.1 for a in default.modules() if isinstance(a, torch.nn.LeakyReLU))
    assert default.head.bias is not None


def test_bad_constructor_arguments():
    for kwargs in (dict(num_classes=0), dict(num_anchors=0), dict(width=0.0)):
        with pytest.raises(ValueError):
            YoloPose(**kwargs)


def test_narrow_channels_last_batchnorm_trains_on_an_nchw_copy(monkeypatch):
    """Below 16 channels a channels_last training input is normalised by the NCHW kernel (PyTorch's
    channels_last one is 5-7x slower there): the same numbers, statistics and gradients, channels_last out."""
    from singleshot6d.model.yolo import CHANNELS_LAST_BN_MIN_CHANNELS, BatchNorm2d

    seen = []
    plain_forward = torch.nn.BatchNorm2d.forward
    monkeypatch.setattr(torch.nn.BatchNorm2d, "forward", lambda self, x: seen.append(x.is_contiguous()) or plain_forward(self, x))
    torch.manual_seed(0)
    for channels, train, nchw_kernel in ((8, True, True), (CHANNELS_LAST_BN_MIN_CHANNELS, True, False), (8, False, False)):
        ours, ref = BatchNorm2d(channels, eps=1e-4), torch.nn.BatchNorm2d(channels, eps=1e-4)
        ours.running_mean.normal_(), ours.running_var.uniform_(0.5, 2)
        ref.load_state_dict(ours.state_dict())
        ours.train(train), ref.train(train)
        x = torch.randn(4, channels, 16, 16, requires_grad=True)
        x_cl = x.detach().contiguous(memory_format=torch.channels_last).requires_grad_(True)
        seen.clear()
        out = ours(x_cl)
        assert seen == [nchw_kernel]
        assert out.is_contiguous(memory_format=torch.channels_last)
        expected = ref(x)
        torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(ours.running_mean, ref.running_mean)
        torch.testing.assert_close(ours.running_var, ref.running_var)
        g = torch.randn_like(x)
        out.backward(g), expected.backward(g)
        torch.testing.assert_close(x_cl.grad, x.grad, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(ours.weight.grad, ref.weight.grad, rtol=1e-4, atol=1e-4)


def test_channels_last_training_computes_the_same_step():
    """module.channels_last changes the memory layout only: outputs and gradients match NCHW."""
    torch.manual_seed(0)
    nchw = YoloPose(num_classes=1, num_anchors=1, width=0.125).train()
    nhwc = YoloPose(num_classes=1, num_anchors=1, width=0.125).train()
    nhwc.load_state_dict(nchw.state_dict())
    nhwc.to(memory_format=torch.channels_last)
    x = torch.rand(2, 3, 64, 64)
    out_a, out_b = nchw(x), nhwc(x.contiguous(memory_format=torch.channels_last))
    assert out_b.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(out_b, out_a, rtol=1e-4, atol=1e-4)
    out_a.square().mean().backward()
    out_b.square().mean().backward()
    # float32 sums in another order, amplified by training-mode BatchNorm over a batch of 2
    for (name, a), b in zip(nchw.named_parameters(), nhwc.parameters()):
        assert (b.grad - a.grad).norm() <= 1e-3 * a.grad.norm(), name  # measured ≤ 1.1e-4
