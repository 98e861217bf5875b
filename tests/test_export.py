"""ONNX export and the onnxruntime runner on small networks."""
import numpy as np
import pytest
import torch

from singleshot6d.model.checkpoint import Checkpoint, model_from_state_dict
from singleshot6d.predict.export import OnnxPredictor, export_onnx, main
from singleshot6d.model import YoloPose, save_darknet_weights
from singleshot6d.model.fast import FastPredictor

WIDTH = 0.125


def randomised(seed, **kwargs):
    """A small YoloPose in eval mode with seeded random weights, biases and BN statistics (outputs of
    order 1)."""
    model = YoloPose(width=WIDTH, **kwargs)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for layer in model.darknet_layers():
            conv = layer if isinstance(layer, torch.nn.Conv2d) else layer.conv
            gain = 2.0 if conv is model.head else 2.0 ** 0.5
            conv.weight.copy_(torch.randn(conv.weight.shape, generator=g) * gain / conv.weight[0].numel() ** 0.5)
            if conv is model.head:
                conv.bias.uniform_(-0.5, 0.5, generator=g)
            else:
                layer.bn.running_mean.uniform_(-0.1, 0.1, generator=g)
                layer.bn.running_var.uniform_(0.8, 1.25, generator=g)
                layer.bn.weight.uniform_(0.8, 1.2, generator=g)
                layer.bn.bias.uniform_(-0.1, 0.1, generator=g)
    return model.eval()


@pytest.fixture(scope="module")
def multi_export(tmp_path_factory):
    model = randomised(0, num_classes=13, num_anchors=5)
    path = tmp_path_factory.mktemp("onnx") / "multi.onnx"
    diff = export_onnx(model, path, sample_size=64, check_sizes=((1, 64, 64), (2, 96, 64)))
    return model, path, diff


@pytest.mark.parametrize("shape", [(1, 3, 64, 64), (2, 3, 128, 96), (4, 3, 160, 160), (1, 3, 32, 224)])
def test_onnx_matches_torch_on_any_batch_and_size(multi_export, shape):
    model, path, diff = multi_export
    assert diff <= 1e-4
    runner = OnnxPredictor(path)
    x = torch.rand(*shape, generator=torch.Generator().manual_seed(sum(shape)))
    with torch.no_grad():
        ref = model(x)
    y = runner(x)
    assert y.dtype == torch.float32 and y.shape == ref.shape == (shape[0], 160, shape[2] // 32, shape[3] // 32)
    assert ref.abs().max() > 0.5
    torch.testing.assert_close(y, ref, rtol=0, atol=1e-4)
    torch.testing.assert_close(runner(x.numpy()), y, rtol=0, atol=0)  # numpy in, same out


def test_runner_metadata_and_errors(multi_export, tmp_path):
    _, path, _ = multi_export
    runner = OnnxPredictor(path)
    assert (runner.num_classes, runner.num_anchors, runner.width, runner.stride) == (13, 5, WIDTH, 32)
    with pytest.raises(ValueError, match="multiples of 32"):
        runner(torch.rand(1, 3, 64, 70))
    with pytest.raises(FileNotFoundError, match="missing.onnx"):
        OnnxPredictor(tmp_path / "missing.onnx")
    with pytest.raises(ValueError, match="opset"):
        export_onnx(YoloPose(width=WIDTH), tmp_path / "x.onnx", opset=13)
    with pytest.raises(ValueError, match="multiples of 32"):
        export_onnx(YoloPose(width=WIDTH), tmp_path / "x.onnx", sample_size=100)
    with pytest.raises(FileExistsError, match="multi.onnx exists"):
        export_onnx(YoloPose(width=WIDTH), path)


def test_onnx_and_fast_path_share_the_call_signature(multi_export):
    model, path, _ = multi_export
    x = torch.rand(2, 3, 64, 96, generator=torch.Generator().manual_seed(5))
    onnx_out = OnnxPredictor(path)(x)
    fast_out = FastPredictor(model, dtype="float32")(x)
    torch.testing.assert_close(onnx_out, fast_out, rtol=0, atol=1e-4)


def test_checkpoint_loading_with_net_prefix(tmp_path):
    model = randomised(1, num_classes=13, num_anchors=5)
    ckpt = {"state_dict": {f"net.{k}": v for k, v in model.state_dict().items()},
            "hyper_parameters": {"model": {"num_classes": 13, "num_anchors": 5}, "lr": 1e-3}}
    torch.save(ckpt, tmp_path / "m.ckpt")
    loaded = Checkpoint(tmp_path / "m.ckpt").network().eval()
    assert (loaded.num_classes, loaded.num_anchors, loaded.width) == (13, 5, WIDTH)
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), model(x), rtol=0, atol=0)
    single = randomised(2)
    assert model_from_state_dict(single.state_dict()).num_outputs == 20  # plain, unprefixed, A = C = 1
    with pytest.raises(ValueError, match="give num_classes and num_anchors"):
        model_from_state_dict(model.state_dict())
    ckpt = {"state_dict": ckpt["state_dict"], "singleshot6d": {"num_classes": 13, "num_anchors": 5, "width": WIDTH}}
    torch.save(ckpt, tmp_path / "meta.ckpt")
    assert Checkpoint(tmp_path / "meta.ckpt").network().num_outputs == 160
    # the architecture the weights do not store comes from the checkpoint's model config
    other = YoloPose(num_classes=13, num_anchors=5, width=WIDTH, leaky_slope=0.3, bn_eps=1e-2).eval()
    other.load_state_dict(model.state_dict())
    net_cfg = {"width": WIDTH, "num_anchors": 5, "leaky_slope": 0.3, "bn_eps": 1e-2}
    torch.save({"state_dict": ckpt["state_dict"], "singleshot6d": {"num_classes": 13, "num_anchors": 5, "net": net_cfg}},
               tmp_path / "arch.ckpt")
    loaded = Checkpoint(tmp_path / "arch.ckpt").network().eval()
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), other(x), rtol=0, atol=0)
        assert not torch.allclose(loaded(x), model(x))
    torch.save({"state_dict": {"net.foo": torch.zeros(1)}}, tmp_path / "bad.ckpt")
    with pytest.raises(ValueError, match="bad.ckpt.*not a YoloPose"):
        Checkpoint(tmp_path / "bad.ckpt").network()


def test_cli_from_weights_and_from_checkpoint(tmp_path, capsys):
    model = randomised(3)
    save_darknet_weights(model, tmp_path / "m.weights")
    out = tmp_path / "m.onnx"
    diff = main(["--weights", str(tmp_path / "m.weights"), "--width", str(WIDTH), "--size", "64", "--out", str(out)])
    assert diff <= 1e-4 and "max |onnxruntime - torch|" in capsys.readouterr().out
    x = np.random.default_rng(0).random((1, 3, 96, 64), dtype=np.float32)
    with torch.no_grad():
        torch.testing.assert_close(OnnxPredictor(out)(x), model(torch.from_numpy(x)), rtol=0, atol=1e-4)

    torch.save({"state_dict": {f"net.{k}": v for k, v in model.state_dict().items()}}, tmp_path / "m.ckpt")
    assert main(["--ckpt", str(tmp_path / "m.ckpt"), "--size", "64", "--out", str(tmp_path / "c.onnx")]) <= 1e-4

    save_darknet_weights(model, tmp_path / "trunk.weights", num_layers=18)
    with pytest.raises(SystemExit):
        main(["--weights", str(tmp_path / "trunk.weights"), "--width", str(WIDTH), "--out", str(tmp_path / "t.onnx")])
    assert "only 18 of 23 layers" in capsys.readouterr().err


@pytest.mark.slow
def test_dynamo_exporter(tmp_path):
    model = randomised(4)
    path = tmp_path / "dynamo.onnx"
    assert export_onnx(model, path, opset=18, sample_size=64, check_sizes=((1, 64, 64), (3, 128, 96)),
                       dynamo=True) <= 1e-4
    assert OnnxPredictor(path).num_classes == 1
