"""Darknet .weights I/O on small networks: round trip, trunk files, headers, size errors."""
import logging

import numpy as np
import pytest
import torch

from singleshot6d.model import (
    DARKNET19_TRUNK_LAYERS,
    DarknetHeader,
    YoloPose,
    load_darknet_weights,
    read_header,
    save_darknet_weights,
)

WIDTH = 0.125


def randomised(seed, **kwargs):
    """A small YoloPose with every parameter and BN statistic drawn at random (variances positive)."""
    model = YoloPose(width=WIDTH, **kwargs)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in model.state_dict().items():
            if t.is_floating_point():
                t.copy_(torch.rand(t.shape, generator=g) + 0.5 if "running_var" in name
                        else torch.randn(t.shape, generator=g))
    return model


def float_state(model):
    return {k: v for k, v in model.state_dict().items() if v.is_floating_point()}


def test_round_trip_is_bit_identical(tmp_path):
    model = randomised(0, num_classes=13, num_anchors=5)
    path = tmp_path / "m.weights"
    size = save_darknet_weights(model, path)
    n_floats = sum(v.numel() for v in float_state(model).values())
    assert size == 16 + 4 * n_floats
    other = YoloPose(num_classes=13, num_anchors=5, width=WIDTH)
    report = load_darknet_weights(other, path)
    assert report.complete and report.layers_loaded == 23
    for k, v in float_state(model).items():
        assert torch.equal(other.state_dict()[k], v), k
    save_darknet_weights(other, tmp_path / "again.weights")
    assert (tmp_path / "again.weights").read_bytes() == path.read_bytes()
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        assert torch.equal(model.eval()(x), other.eval()(x))


def test_trunk_file_loads_first_layers_and_says_so(tmp_path, caplog):
    source = randomised(1)
    path = tmp_path / "darknet19.conv.23"
    save_darknet_weights(source, path, num_layers=DARKNET19_TRUNK_LAYERS)
    target = YoloPose(width=WIDTH, num_classes=3, num_anchors=2)  # another head: the trunk still fits
    before = [{k: v.clone() for k, v in layer.state_dict().items()} for layer in target.darknet_layers()]
    with caplog.at_level(logging.WARNING, logger="singleshot6d.model.darknet"):
        report = load_darknet_weights(target, path)
    assert (report.layers_loaded, report.layers_total, report.complete) == (18, 23, False)
    assert "loaded 18 of 23 darknet layers" in caplog.text
    for i, (src, dst) in enumerate(zip(source.darknet_layers(), target.darknet_layers())):
        expected = src.state_dict() if i < DARKNET19_TRUNK_LAYERS else before[i]
        for k, v in dst.state_dict().items():
            if v.is_floating_point():
                assert torch.equal(v, expected[k]), (i, k)
    # the trunk ends where Darknet-19 ends: after the 5th max-pool's 5 convs, before YOLOv2's extra convs
    assert target.darknet_layers()[DARKNET19_TRUNK_LAYERS - 1] is target.stage2[5]


def test_init_weights_config_loads_a_trunk(tmp_path):
    from singleshot6d.model.checkpoint import build_net

    path = tmp_path / "trunk.weights"
    source = randomised(2)
    save_darknet_weights(source, path, num_layers=DARKNET19_TRUNK_LAYERS)
    model = build_net({"width": WIDTH, "init_weights": str(path)}, num_classes=1)
    assert torch.equal(model.stage2[-3].conv.weight, source.stage2[-3].conv.weight)
    assert not torch.equal(model.stage2[-1].conv.weight, source.stage2[-1].conv.weight)


@pytest.mark.parametrize("header,nbytes", [
    (DarknetHeader(0, 0, 0, 0), 16),
    (DarknetHeader(0, 1, 0, 12345), 16),          # major·10 + minor < 2: int32 seen
    (DarknetHeader(0, 2, 0, 32_013_312_000), 20),  # int64 seen (darknet ≥ 0.2), beyond int32
    (DarknetHeader(1, 0, 0, 7), 20),
])
def test_both_header_forms(tmp_path, header, nbytes):
    model = randomised(3)
    path = tmp_path / "h.weights"
    size = save_darknet_weights(model, path, header=header)
    assert header.nbytes == nbytes
    assert size == nbytes + 4 * sum(v.numel() for v in float_state(model).values())
    assert read_header(path) == header
    other = YoloPose(width=WIDTH)
    report = load_darknet_weights(other, path)
    assert report.header == header and report.complete
    for k, v in float_state(model).items():
        assert torch.equal(other.state_dict()[k], v), k


def _write(path, header, floats):
    path.write_bytes(header.to_bytes() + np.asarray(floats, dtype="<f4").tobytes())


def test_wrong_sizes_are_errors_naming_expected_and_actual(tmp_path):
    model = YoloPose(width=WIDTH)
    full = sum(v.numel() for v in float_state(model).values())
    first = model.stage1[0]
    layer0 = sum(t.numel() for t in (first.conv.weight, *first.bn.parameters())) + 2 * first.bn.num_features

    path = tmp_path / "bad.weights"
    _write(path, DarknetHeader(), np.zeros(layer0 + 3))  # mid-layer
    with pytest.raises(ValueError, match=rf"bad\.weights.*{layer0 + 3:,}.*{full:,}.*1 layers = {layer0:,}"):
        load_darknet_weights(model, path)

    _write(path, DarknetHeader(), np.zeros(full + 20))  # too many floats
    with pytest.raises(ValueError, match=rf"{full + 20:,} floats.*full model needs {full:,}"):
        load_darknet_weights(model, path)

    _write(path, DarknetHeader(), np.zeros(0))  # header only
    with pytest.raises(ValueError, match="holds 0 floats"):
        load_darknet_weights(model, path)

    path.write_bytes(DarknetHeader().to_bytes() + b"\0" * 6)  # not whole float32s
    with pytest.raises(ValueError, match="not a whole number of float32"):
        load_darknet_weights(model, path)

    path.write_bytes(b"\0" * 10)
    with pytest.raises(ValueError, match="too short"):
        load_darknet_weights(model, path)

    # a 16-byte header read as the 20-byte form shifts everything by one float: caught by the size check
    _write(path, DarknetHeader(0, 2, 0, 0), np.zeros(full - 1))
    with pytest.raises(ValueError, match="not a layer boundary"):
        load_darknet_weights(model, path)


def test_save_num_layers_out_of_range_and_no_silent_overwrite(tmp_path):
    with pytest.raises(ValueError, match="num_layers"):
        save_darknet_weights(YoloPose(width=WIDTH), tmp_path / "x.weights", num_layers=24)
    path = tmp_path / "m.weights"
    save_darknet_weights(randomised(4), path)
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="m.weights exists"):
        save_darknet_weights(YoloPose(width=WIDTH), path)
    assert path.read_bytes() == before
    save_darknet_weights(YoloPose(width=WIDTH), path, overwrite=True)
    assert path.read_bytes() != before
