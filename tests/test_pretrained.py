"""Starting weights from PyTorch files and the packaged trunk (singleshot6d.model.pretrained)."""
import logging

import pytest
import torch

from singleshot6d.model import pretrained
from singleshot6d.model.pretrained import load_init_weights, load_torch_weights, packaged_trunk, save_trunk
from singleshot6d.model.yolo import YoloPose

WIDTH = 0.125


def randomised(seed: int, **kwargs) -> YoloPose:
    torch.manual_seed(seed)
    model = YoloPose(width=WIDTH, **kwargs)
    with torch.no_grad():
        for k, v in model.state_dict().items():
            if v.is_floating_point():  # a positive running variance, else BatchNorm gives NaN
                v.copy_(torch.rand_like(v) + 0.5 if k.endswith("running_var") else torch.randn_like(v))
    return model


def _started(init_weights: str) -> YoloPose:
    """A network of WIDTH with ``model.init_weights`` loaded."""
    model = YoloPose(width=WIDTH)
    load_init_weights(model, init_weights)
    return model


def test_a_lightning_checkpoint_starts_a_model_of_other_classes(tmp_path, caplog):
    source = randomised(0, num_classes=1)
    path = tmp_path / "run.ckpt"
    torch.save({"state_dict": {f"net.{k}": v for k, v in source.state_dict().items()}, "epoch": 3}, path)
    target = randomised(1, num_classes=3)
    head_before = target.head.weight.clone()
    with caplog.at_level(logging.INFO, logger="singleshot6d.model.pretrained"):
        report = load_torch_weights(target, path)
    assert torch.equal(target.stage2[-1].conv.weight, source.stage2[-1].conv.weight)
    assert torch.equal(target.fuse.bn.running_var, source.fuse.bn.running_var)
    assert torch.equal(target.head.weight, head_before)  # 1 class → 3 classes: the head keeps its init
    assert set(report.kept) == {"head.weight", "head.bias"}
    assert "kept at initialisation: head" in caplog.text


def test_the_same_classes_copy_everything_and_outputs_match(tmp_path):
    source = randomised(0).eval()
    path = tmp_path / "w.pt"
    torch.save(source.state_dict(), path)
    target = _started(str(path)).eval()
    x = torch.rand(1, 3, 64, 64)
    assert torch.equal(target(x), source(x))


def test_another_width_is_an_error_naming_the_file(tmp_path):
    path = tmp_path / "wide.pt"
    torch.save(randomised(0).state_dict(), path)
    with pytest.raises(ValueError, match=r"wide\.pt: its trunk does not fit this network \(width 0.25"):
        load_torch_weights(YoloPose(width=0.25), path)


def test_not_a_state_dict_and_missing_files_are_errors(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_text("not torch")
    with pytest.raises(ValueError, match="junk.pt: not a PyTorch checkpoint"):
        load_torch_weights(YoloPose(width=WIDTH), junk)
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_init_weights(YoloPose(width=WIDTH), tmp_path / "none.ckpt")


def test_save_trunk_writes_float16_without_the_head_and_loads_back(tmp_path):
    source = randomised(0, num_classes=2)
    ckpt = tmp_path / "run.ckpt"
    torch.save({"state_dict": {f"net.{k}": v for k, v in source.state_dict().items()}}, ckpt)
    written = save_trunk(ckpt, tmp_path / "trunk.pt")
    stored = torch.load(tmp_path / "trunk.pt")
    assert not any(k.startswith("head.") for k in stored) and written["tensors"] == len(stored)
    assert stored["fuse.conv.weight"].dtype == torch.float16
    target = _started(str(tmp_path / "trunk.pt"))
    assert torch.allclose(target.fuse.conv.weight, source.fuse.conv.weight.half().float())


def test_pretrained_reads_the_packaged_trunk_of_the_width(tmp_path, monkeypatch):
    monkeypatch.setattr(pretrained, "PACKAGED_DIR", tmp_path)
    with pytest.raises(FileNotFoundError, match=r"no pose-pretrained trunk for width 0.125 .*it has: none"):
        packaged_trunk(WIDTH)
    source = randomised(0)
    torch.save(source.state_dict(), tmp_path / "src.pt")
    assert pretrained.main(["--width", str(WIDTH), str(tmp_path / "src.pt")]) == 0
    assert packaged_trunk(WIDTH) == tmp_path / "trunk_w0.125.pt"
    target = _started("pretrained")
    assert torch.allclose(target.stage1[0].conv.weight, source.stage1[0].conv.weight.half().float())
    with pytest.raises(SystemExit):  # nothing is overwritten
        pretrained.main(["--width", str(WIDTH), str(tmp_path / "src.pt")])


def test_darknet_files_are_read_whatever_their_name_and_torch_files_by_content(tmp_path):
    from singleshot6d.model.darknet import save_darknet_weights

    source = randomised(0)
    save_darknet_weights(source, tmp_path / "darknet19_448.conv.23", num_layers=18)
    torch.save(source.state_dict(), tmp_path / "weights.bin")  # a torch file with no torch suffix
    for name in ("darknet19_448.conv.23", "weights.bin"):
        target = _started(str(tmp_path / name))
        assert torch.equal(target.stage1[0].conv.weight, source.stage1[0].conv.weight), name
