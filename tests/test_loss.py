"""RegionLoss: parity with the released code on the reference fixtures, and behaviour by definition."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from singleshot6d.model.anchors import OCCLUSION_ANCHORS, centred_iou
from singleshot6d.training.loss import REDUCTIONS, RegionLoss
from singleshot6d.training.targets import LossWeights, confidence_function

CASES = [
    "single_s0_416",
    "single_near_s0_416",
    "single_sil_s0_416",
    "single_b2_s0_416",
    "multi_s0_416",
    "multi_b2_s0_416",
]


def load_case(reference_dir, case):
    """Raw output (B,C,13,13), targets (B,N,19) float32 as the reference feeds them, meta, targets.npz."""
    d = reference_dir / "loss" / case
    meta = json.loads((d / "loss.json").read_text())
    out_path = d / "output.npy" if (d / "output.npy").exists() else reference_dir / meta["output"]
    output = np.load(out_path)
    labels = [np.loadtxt(d / f, ndmin=2) for f in meta["label_files"]]
    n = max(len(lab) for lab in labels)
    targets = np.full((len(labels), n, 19), -1.0, dtype=np.float32)
    for b, lab in enumerate(labels):
        targets[b, : len(lab)] = lab[:, :19]
    ref = dict(np.load(d / "targets.npz"))
    return torch.tensor(output), torch.tensor(targets), meta, ref, d


def reference_loss(meta):
    multi = meta["variant"] == "multi"
    return RegionLoss.reference(num_classes=13 if multi else 1, num_anchors=5 if multi else 1)


def run_weights(run):
    w = LossWeights.reference()
    return w if run["conf_in_loss"] else w.without_confidence()


@pytest.mark.parametrize("case", CASES)
def test_targets_match_reference(reference_dir, case):
    output, targets, meta, ref, _ = load_case(reference_dir, case)
    loss = reference_loss(meta)
    t = loss.build_targets(output, targets, (640, 480))
    dense = t.dense()
    np.testing.assert_array_equal(dense["coord_mask"].numpy(), ref["coord_mask"])
    np.testing.assert_array_equal(t.conf_weight(LossWeights.reference()).numpy(), ref["conf_mask"])
    np.testing.assert_allclose(dense["tx"].numpy(), ref["tx"], atol=1e-6)
    np.testing.assert_allclose(dense["ty"].numpy(), ref["ty"], atol=1e-6)
    if "cls_mask" in ref:
        np.testing.assert_array_equal(dense["cls_mask"].numpy(), ref["cls_mask"])
        np.testing.assert_array_equal(dense["tcls"].numpy(), ref["tcls"])
    run = next(iter(meta["runs"].values()))
    cells = [tuple(c) for c in run["responsible_cells_b_a_row_col"]]
    ours = [tuple(c) for c in torch.nonzero(t.responsible).tolist()]
    assert sorted(ours) == sorted(cells)
    assert int(t.silenced[~t.responsible].sum()) == int((ref["conf_mask"] == 0).sum())
    # tconf at the responsible cells, in the fixture's order
    tconf_map = dense["tconf"].numpy()
    got = [tconf_map[c] for c in cells]
    if meta["variant"] == "single":
        np.testing.assert_allclose(tconf_map, ref["tconf"], atol=1e-5)
    else:
        # fixed: the assigned anchor's own prediction, not the released code's anchor 4 of image b-1
        np.testing.assert_allclose(got, run["tconf_correct_assigned_anchor"], atol=1e-5)
        assert np.abs(np.array(got) - np.array(run["tconf_reference_buggy"])).max() > 1e-2


@pytest.mark.parametrize("case", CASES)
def test_loss_values_and_gradients_match_reference(reference_dir, case):
    output, targets, meta, ref, d = load_case(reference_dir, case)
    loss = reference_loss(meta)
    multi = meta["variant"] == "multi"
    for run in meta["runs"].values():
        x = output.clone().requires_grad_(True)
        res = loss(x, targets, (640, 480), run_weights(run))
        res["loss"].backward()
        expected_total = run["DERIVED_total_with_correct_tconf"] if multi else run["total_loss"]
        np.testing.assert_allclose(res["loss"].item(), expected_total, rtol=1e-5)
        np.testing.assert_allclose(res["loss_x"].item(), run["loss_x"], rtol=1e-5)
        np.testing.assert_allclose(res["loss_y"].item(), run["loss_y"], rtol=1e-5)
        if multi:
            np.testing.assert_allclose(res["loss_cls"].item(), run["loss_cls"], rtol=1e-5)
        else:
            assert res["loss_cls"].item() == 0.0
        if run["conf_in_loss"]:
            conf_expected = run["DERIVED_loss_conf_with_correct_tconf"] if multi else run["loss_conf"]
            np.testing.assert_allclose(res["loss_conf"].item(), conf_expected, rtol=1e-5)
        else:
            assert res["loss_conf"].item() == 0.0
        total_parts = res["loss_x"] + res["loss_y"] + res["loss_conf"] + res["loss_cls"]
        assert res["loss"].item() == pytest.approx(total_parts.item(), rel=1e-7)
        assert res["n_gt"].item() == run["nGT"]
        assert res["n_correct"].item() == run["nCorrect"]

        grad_ref = np.load(d / run["grad_file"])
        if not multi or not run["conf_in_loss"]:
            np.testing.assert_allclose(x.grad.numpy(), grad_ref, atol=1e-5)
            continue
        # With the released (buggy) tconf substituted, the gradients match the reference everywhere ...
        t = loss.build_targets(output, targets, (640, 480))
        b = torch.arange(t.anchor.shape[0]).view(-1, 1).expand_as(t.anchor)
        t.tconf = torch.tensor(ref["tconf"])[b, t.anchor, t.row, t.col]
        x2 = output.clone().requires_grad_(True)
        res_buggy = loss.loss_from_targets(x2, t, run_weights(run))
        res_buggy["loss"].backward()
        np.testing.assert_allclose(res_buggy["loss"].item(), run["total_loss"], rtol=1e-5)
        np.testing.assert_allclose(x2.grad.numpy(), grad_ref, atol=1e-5)
        # ... and our corrected gradient differs only in the conf channel of the responsible cells.
        diff = (x.grad - x2.grad).view(output.shape[0], 5, 32, 13, 13)
        changed = torch.nonzero(diff.abs() > 1e-7).tolist()
        resp = torch.nonzero(t.responsible).tolist()
        assert changed and all(c[2] == 18 and [c[0], c[1], c[3], c[4]] in resp for c in changed)


def test_documented_reference_bug_values(reference_dir):
    """The released multi-object code's tconf differs from the assigned anchor's (fixture table)."""
    _, _, meta, _, _ = load_case(reference_dir, "multi_b2_s0_416")
    run = meta["runs"]["epoch16"]
    assert run["tconf_reference_buggy"][0] != pytest.approx(run["tconf_correct_assigned_anchor"][0], abs=1e-3)
    assert "best_n" in RegionLoss.reference.__doc__


def test_confidence_function_by_definition():
    d = torch.tensor([0.0, 15.0, 29.999, 30.0, 100.0])
    c = confidence_function(d, 30.0, 2.0)
    assert c[0].item() == pytest.approx(1.0)
    assert c[1].item() == pytest.approx((math.e - 1) / (math.e**2 - 1), rel=1e-6)
    assert 0 < c[2].item() < 1e-3
    assert c[3].item() == 0.0 and c[4].item() == 0.0


def _raw_single(seed=0, batch=1, grid=13, channels=20):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, channels, grid, grid, generator=g)


def _target_rows(points_norm, cls=0):
    """(9,2) normalised points → one 19-row."""
    return np.concatenate([[cls], np.asarray(points_norm, dtype=np.float64).reshape(-1)]).astype(np.float32)


def _box_points(cx, cy, w, h):
    """9 normalised points: centroid (cx, cy) and 8 'corners' spanning a w×h box around it."""
    xs = [cx - w / 2, cx + w / 2]
    ys = [cy - h / 2, cy + h / 2]
    corners = [[xs[i % 2], ys[(i // 2) % 2]] for i in range(8)]
    return np.array([[cx, cy]] + corners)


def test_image_without_objects():
    loss = RegionLoss()
    out = _raw_single(batch=2).requires_grad_(True)
    for n in (0, 3):
        targets = torch.full((2, n, 19), -1.0)
        targets[:, :, 1:] = float("nan")  # padding content must never leak
        res = loss(out, targets, (640, 480))
        expected_conf = 0.5 * 0.1 * (torch.sigmoid(out[:, 18]) ** 2).sum().item() / 2
        assert res["loss_x"].item() == 0.0 and res["loss_y"].item() == 0.0 and res["loss_cls"].item() == 0.0
        assert res["loss_conf"].item() == pytest.approx(expected_conf, rel=1e-5)
        assert res["n_gt"].item() == 0
        out.grad = None
        res["loss"].backward()
        assert torch.isfinite(out.grad).all()


def test_mixed_batch_with_padding_matches_per_image():
    """Per-image losses add up (sum reduction) whatever the padding; image_mean divides by B."""
    loss = RegionLoss.reference()
    out = _raw_single(seed=3, batch=2)
    rows = torch.full((2, 2, 19), -1.0)
    rows[0, 0] = torch.tensor(_target_rows(_box_points(0.4, 0.6, 0.2, 0.3)))
    both = loss(out, rows, (640, 480))["loss"].item()
    first = loss(out[:1], rows[:1, :1], (640, 480))["loss"].item()
    second = loss(out[1:], rows[1:, :0], (640, 480))["loss"].item()
    assert both == pytest.approx(first + second, rel=1e-6)
    mean = RegionLoss.reference(reduction="image_mean")(out, rows, (640, 480))["loss"].item()
    assert mean == pytest.approx(both / 2, rel=1e-6)


def test_two_objects_in_one_cell_use_different_anchors():
    loss = RegionLoss(num_classes=3, num_anchors=5)  # Occlusion anchors
    out = torch.zeros(1, 5 * 22, 13, 13, requires_grad=True)
    small = _box_points(0.50, 0.50, 1.48 / 13, 2.24 / 13)  # anchor 0's shape
    large = _box_points(0.51, 0.52, 3.49 / 13, 5.89 / 13)  # anchor 4's shape, same cell (6, 6)
    targets = torch.tensor(np.stack([_target_rows(small, 1), _target_rows(large, 2)]))[None]
    t = loss.build_targets(out, targets, (640, 480))
    assert t.anchor.tolist() == [[0, 4]] and t.keep.all()
    assert sorted(torch.nonzero(t.responsible).tolist()) == [[0, 0, 6, 6], [0, 4, 6, 6]]
    dense = t.dense()
    assert dense["tcls"][0, 0, 6, 6].item() == 1 and dense["tcls"][0, 4, 6, 6].item() == 2
    # point 1 = (min x, min y) of the box
    assert dense["tx"][1, 0, 4, 6, 6].item() == pytest.approx((0.51 - 3.49 / 26) * 13 - 6, abs=1e-5)
    res = loss(out, targets, (640, 480))
    res["loss"].backward()
    g = out.grad.view(5, 22, 13, 13)
    assert g[0, :18, 6, 6].abs().sum() > 0 and g[4, :18, 6, 6].abs().sum() > 0
    assert g[1:4, :18].abs().sum() == 0  # no coordinate gradient for anchors without an object


def test_same_cell_and_anchor_later_object_wins():
    loss = RegionLoss()
    out = torch.zeros(1, 20, 13, 13)
    first = _box_points(0.50, 0.50, 0.2, 0.2)
    second = _box_points(0.52, 0.53, 0.3, 0.1)
    targets = torch.tensor(np.stack([_target_rows(first), _target_rows(second)]))[None]
    t = loss.build_targets(out, targets, (640, 480))
    assert t.keep.tolist() == [[False, True]]
    assert t.dense()["tx"][0, 0, 0, 6, 6].item() == pytest.approx(0.52 * 13 - 6, abs=1e-5)
    assert loss(out, targets, (640, 480))["n_gt"].item() == 2


def test_single_is_multi_with_one_anchor_and_one_class(reference_dir):
    """The single-object model is the general path with A = 1, C = 1: explicit anchor shapes and the
    anchor-box rule change nothing, and a 5-anchor head whose objects all pick anchor 0 gives the
    single loss on that anchor's channels (plus the no-object conf of the other anchors)."""
    output, targets, meta, _, _ = load_case(reference_dir, "single_b2_s0_416")
    single = RegionLoss.reference()(output, targets, (640, 480))
    general = RegionLoss.reference(num_classes=1, num_anchors=1, anchors=[[2.5, 3.5]], anchor_box_points="corners")(
        output, targets, (640, 480)
    )
    for k in ("loss", "loss_x", "loss_y", "loss_conf", "loss_cls"):
        assert single[k].item() == general[k].item()
    # five anchors, anchor 0 is the single head, others far-off predictions with conf logit -inf-ish
    rest = torch.zeros(2, 4 * 20, 13, 13)
    rest[:, 18::20] = -30.0
    multi_out = torch.cat([output, rest], dim=1)
    huge = [[100.0, 100.0]] + [[1e-3, 1e-3]] * 4  # every object best fits anchor 0
    multi = RegionLoss.reference(num_classes=1, num_anchors=5, anchors=huge)(multi_out, targets, (640, 480))
    for k in ("loss_x", "loss_y", "loss_cls"):
        assert multi[k].item() == pytest.approx(single[k].item(), rel=1e-6)
    assert multi["loss_conf"].item() == pytest.approx(single["loss_conf"].item(), rel=1e-5)


def test_centroid_outside_image_is_clamped():
    loss = RegionLoss()
    pts = _box_points(1.2, -0.1, 0.2, 0.2)
    t = loss.build_targets(torch.zeros(1, 20, 13, 13), torch.tensor(_target_rows(pts))[None, None], (640, 480))
    assert (t.row.item(), t.col.item()) == (0, 12)
    assert t.tx[0, 0, 0].item() == pytest.approx(0.999 * 13 - 12, abs=1e-5)
    assert t.ty[0, 0, 0].item() == pytest.approx(0.0, abs=1e-6)
    assert t.tx[0, 0, 1].item() == pytest.approx((1.2 - 0.1) * 13 - 12, abs=1e-5)  # corners unclamped


def test_sil_thresh_and_threshold_px_are_arguments():
    """A perfect prediction at a non-responsible cell is silenced; with a huge sil_thresh it is not."""
    out = torch.zeros(1, 20, 13, 13)
    pts = _box_points(0.5, 0.5, 0.2, 0.2)
    # cell (6,7) predicts the 8 corners exactly; its centroid can only reach column 7 (0.5 cell = 25 px off)
    tx = pts[:, 0] * 13 - 7
    ty = pts[:, 1] * 13 - 6
    out[0, 2:18:2, 6, 7] = torch.tensor(tx[1:], dtype=torch.float32)
    out[0, 3:18:2, 6, 7] = torch.tensor(ty[1:], dtype=torch.float32)
    out[0, 0, 6, 7] = -20.0  # centroid x = sigmoid(-20) + 7 ≈ 7 cells, truth 6.5
    out[0, 1, 6, 7] = 0.0  # sigmoid 0.5 → 6.5 rows: exact
    targets = torch.tensor(_target_rows(pts))[None, None]
    t = RegionLoss(conf_threshold_px=30).build_targets(out, targets, (640, 480))
    assert t.silenced[0, 0, 6, 7] and not t.responsible[0, 0, 6, 7]
    assert RegionLoss(conf_threshold_px=30).conf_threshold_px == 30
    t2 = RegionLoss(sil_thresh=0.99).build_targets(out, targets, (640, 480))
    assert not t2.silenced[0, 0, 6, 7]


def test_anchor_choice_by_centred_iou():
    anchors = torch.tensor(OCCLUSION_ANCHORS)
    iou = centred_iou(torch.tensor([[1.482, 2.2412], [3.5, 5.9]]), anchors)
    assert iou.argmax(-1).tolist() == [0, 4]
    assert iou[0, 0].item() == pytest.approx(1.0)
    assert centred_iou(torch.tensor([[2.0, 1.0]]), torch.tensor([[1.0, 2.0]]))[0, 0].item() == pytest.approx(1 / 3)


def test_bad_inputs_raise_clear_errors():
    loss = RegionLoss(num_classes=2, num_anchors=1)
    with pytest.raises(ValueError, match="channels"):
        loss(torch.zeros(1, 20, 13, 13), torch.zeros(1, 1, 19), (640, 480))
    with pytest.raises(ValueError, match="class ids"):
        loss(torch.zeros(1, 21, 13, 13), torch.tensor([[[5.0] + [0.5] * 18]]), (640, 480))
    with pytest.raises(ValueError, match="targets"):
        loss(torch.zeros(1, 21, 13, 13), torch.zeros(1, 1, 21), (640, 480))
    with pytest.raises(ValueError, match="anchors"):
        RegionLoss(num_anchors=3)
    with pytest.raises(ValueError, match="image_size"):
        loss(torch.zeros(2, 21, 13, 13), torch.zeros(2, 1, 19), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="point_loss must be one of"):
        RegionLoss(point_loss="l2")
    with pytest.raises(ValueError, match="point_beta must be >= 0"):
        RegionLoss(point_loss="smooth_l1", point_beta=-0.1)


def test_the_point_loss_key_reaches_the_training_criterion():
    """``loss.point_loss`` / ``loss.point_beta`` (conf/loss/paper.yaml: the paper's mse) configure the
    module's RegionLoss; the composed default is the paper's."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    from singleshot6d.training.module import PoseModule

    GlobalHydra.instance().clear()
    conf = Path(__file__).resolve().parents[1] / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        assert compose("train").loss.point_loss == "mse"
        cfg = compose("train", ["loss.point_loss=smooth_l1", "loss.point_beta=0.05"])
    module = PoseModule(objects=[{"name": "duck"}], net={"width": 0.125}, loss=OmegaConf.to_container(cfg.loss))
    criterion = module._make_criterion(None)
    assert (criterion.point_loss, criterion.point_beta) == ("smooth_l1", 0.05)


def test_two_phase_weights():
    w = LossWeights()
    assert (w.point, w.conf_object, w.conf_noobject, w.cls) == (1.0, 5.0, 0.1, 1.0)
    pre = w.without_confidence()
    assert pre.conf_object == 0.0 and pre.conf_noobject == 0.0 and pre.point == 1.0
    assert LossWeights.reference().conf_noobject == 1.0


@pytest.mark.parametrize("sil_thresh", [0.0, 0.3, 0.6, 0.95])
def test_sparse_silencing_equals_dense_definition(sil_thresh):
    """The screened computation of the sil_thresh rule equals the dense max-over-objects definition,
    on predictions placed close to three objects so that many cells score high."""
    g = torch.Generator().manual_seed(7)
    B, A, C, S, N = 2, 3, 2, 13, 3
    loss = RegionLoss(num_classes=C, num_anchors=A, anchors=[[1, 1], [2, 2], [3, 4]], sil_thresh=sil_thresh,
                      conf_threshold_px=40)
    targets = torch.full((B, N + 1, 19), -1.0)
    targets[:, :N, 0] = torch.randint(0, C, (B, N), generator=g).float()
    centre = torch.rand(B, N, 1, 2, generator=g) * 0.6 + 0.2
    targets[:, :N, 1:] = (centre + (torch.rand(B, N, 9, 2, generator=g) - 0.5) * 0.2).reshape(B, N, 18)
    # every prediction copies a random object's points (+ noise) so that many pairs are near
    raw = torch.randn(B, A, 19 + C, S, S, generator=g)
    pick = torch.randint(0, N, (B, A, S, S), generator=g)
    pts = targets[:, :N, 1:].view(B, N, 9, 2)
    chosen = pts[torch.arange(B).view(B, 1, 1, 1), pick]  # (B,A,S,S,9,2)
    spread = torch.rand(B, A, S, S, 1, 1, generator=g) ** 3 * 0.05  # 0 … ~30 px noise per prediction
    chosen = chosen + torch.randn(chosen.shape, generator=g) * spread
    grid = torch.stack(torch.meshgrid(torch.arange(S), torch.arange(S), indexing="xy"), -1).float()  # (S,S,2) x,y
    off = chosen * S - grid.view(1, 1, S, S, 1, 2)
    off[..., 0, :] = torch.logit(off[..., 0, :].clamp(1e-4, 1 - 1e-4))
    raw[:, :, :18] = off.reshape(B, A, S, S, 18).permute(0, 1, 4, 2, 3)
    raw = raw.reshape(B, A * (19 + C), S, S)
    t = loss.build_targets(raw, targets, (640, 480))

    from singleshot6d.model.head import grid_points, split_head

    px, py = grid_points(split_head(raw, C, A))
    gx, gy = targets[:, :, 1::2].clone(), targets[:, :, 2::2].clone()
    gx[..., 0], gy[..., 0] = gx[..., 0].clamp(0, 0.999), gy[..., 0].clamp(0, 0.999)
    dx = (px.unsqueeze(1) - gx.view(B, N + 1, 1, 9, 1, 1)) * 640
    dy = (py.unsqueeze(1) - gy.view(B, N + 1, 1, 9, 1, 1)) * 480
    dense = confidence_function(torch.sqrt(dx * dx + dy * dy), 40.0, 2.0).mean(3)  # (B,N,A,S,S)
    dense = torch.where((targets[:, :, 0] >= 0).view(B, N + 1, 1, 1, 1), dense, 0.0).amax(1)
    expected = dense > sil_thresh
    margin = (dense - sil_thresh).abs() > 1e-5  # ignore float ties at the threshold
    assert int(expected.sum()) > 0 and (sil_thresh == 0.0 or int(expected.sum()) < expected.numel())
    assert torch.equal(t.silenced[margin], expected[margin])


def test_gradients_of_every_part_and_repeated_backward():
    """Each returned part is differentiable on its own, and backward with retain_graph can repeat."""
    loss = RegionLoss(num_classes=3, num_anchors=5)
    g = torch.Generator().manual_seed(2)
    raw = torch.randn(2, 5 * 22, 13, 13, generator=g, dtype=torch.float64, requires_grad=True)
    targets = torch.full((2, 2, 19), -1.0, dtype=torch.float64)
    targets[0, 0] = torch.tensor(_target_rows(_box_points(0.3, 0.4, 0.2, 0.3), 1))
    targets[1, 1] = torch.tensor(_target_rows(_box_points(0.6, 0.5, 0.1, 0.4), 2))
    res = loss(raw, targets, (640, 480))
    total = torch.autograd.grad(res["loss"], raw, retain_graph=True)[0]
    names = ("loss_x", "loss_y", "loss_conf", "loss_cls")
    parts = [torch.autograd.grad(res[k], raw, retain_graph=True)[0] for k in names]
    torch.testing.assert_close(total, sum(parts))
    res["loss"].backward(retain_graph=True)
    first = raw.grad.clone()
    raw.grad = None
    res["loss"].backward()
    torch.testing.assert_close(raw.grad, first)


def _points_by_definition(out, A):
    """The predicted x and y (K,B,A,H,W) in grid cells relative to each cell (σ for the centroid)."""
    B, _, H, W = out.shape
    head = out.view(B, A, -1, H, W)
    x = torch.cat([torch.sigmoid(head[:, :, 0:1]), head[:, :, 2:18:2]], 2).movedim(2, 0)
    y = torch.cat([torch.sigmoid(head[:, :, 1:2]), head[:, :, 3:18:2]], 2).movedim(2, 0)
    return x, y


def _loss_by_definition(out, t, w, scale, point_loss="mse", beta=0.0):
    """The loss terms of the module docstring, written densely in the released code's layout with
    autograd: (total, x, y, conf, cls); ρ is ½e² (mse) or torch's smooth L1 of the given β."""
    def rho(e):
        return 0.5 * e**2 if point_loss == "mse" else torch.nn.functional.smooth_l1_loss(
            e, torch.zeros_like(e), reduction="none", beta=beta)

    B, _, H, W = out.shape
    A = t.conf.shape[1]
    head = out.view(B, A, -1, H, W)
    maps = t.dense()
    mask = maps["coord_mask"]
    x, y = _points_by_definition(out, A)
    loss_x = w.point * (mask * rho(x - maps["tx"])).sum() * scale
    loss_y = w.point * (mask * rho(y - maps["ty"])).sum() * scale
    conf = torch.sigmoid(head[:, :, 18])
    loss_conf = 0.5 * (t.conf_weight(w) * (conf - t.conf_target()) ** 2).sum() * scale
    logits = head[:, :, 19:].movedim(2, -1)[maps["cls_mask"] > 0]
    loss_cls = w.cls * torch.nn.functional.cross_entropy(
        logits, maps["tcls"][maps["cls_mask"] > 0].long(), reduction="sum") * scale
    return loss_x + loss_y + loss_conf + loss_cls, loss_x, loss_y, loss_conf, loss_cls


@pytest.mark.parametrize("reduction, point_loss, beta", [
    *((r, "mse", 0.0) for r in REDUCTIONS), ("image_mean", "smooth_l1", 0.3), ("sum", "smooth_l1", 0.0)])
def test_analytic_gradient_of_every_part_equals_autograd_of_the_definition(reduction, point_loss, beta):
    """The values and analytic derivatives of all five returned terms equal autograd's of the loss
    written out by definition, on a head with kept objects, a dropped duplicate (same cell and
    anchor), padding, silenced cells and a prediction near its object (so that tconf > 0); for the
    paper's squared point error and for the smooth L1 (β = 0.3 cells: errors on both sides of β; β = 0: L1)."""
    B, A, C, S = 2, 2, 3, 4
    w = LossWeights(point=1.3, conf_object=5.0, conf_noobject=0.1, cls=0.7)
    loss = RegionLoss(num_classes=C, num_anchors=A, anchors=[[1, 1], [2, 3]], reduction=reduction, weights=w,
                      point_loss=point_loss, point_beta=beta)
    g = torch.Generator().manual_seed(5)
    raw = torch.randn(B, A, 19 + C, S, S, generator=g, dtype=torch.float64)
    targets = torch.full((B, 4, 19), -1.0, dtype=torch.float64)
    targets[0, 0] = torch.tensor(_target_rows(_box_points(0.3, 0.4, 0.2, 0.3), 1))
    targets[0, 1] = torch.tensor(_target_rows(_box_points(0.32, 0.41, 0.2, 0.3), 2))  # same cell + anchor
    targets[0, 2] = torch.tensor(_target_rows(_box_points(0.7, 0.6, 0.4, 0.5), 0))
    targets[1, 0] = torch.tensor(_target_rows(_box_points(0.6, 0.5, 0.1, 0.4), 2))
    # anchor 0 of image 1's object cell predicts it to ~5 px (tconf > 0), and so does its right neighbour
    pts = targets[1, 0, 1:].view(9, 2) * S
    col, row = int(pts[0, 0]), int(pts[0, 1])
    off = pts - torch.tensor([col, row], dtype=torch.float64) + 0.02
    off[0] = torch.logit(off[0])
    raw[1, :, :18, row, col] = off.flatten()
    raw[1, 0, :18, row, col + 1] = (off - torch.tensor([1.0, 0.0], dtype=torch.float64)).flatten()
    raw[1, 0, 0, row, col + 1] = raw[1, 0, 0, row, col]  # centroid: the same offset in its own cell
    raw = raw.reshape(B, -1, S, S)
    t = loss.build_targets(raw, targets, (640, 480))
    assert t.keep.sum() == 3 and t.valid.sum() == 4 and (t.tconf > 0.3).any() and (t.silenced & ~t.responsible).any()
    x = raw.clone().requires_grad_(True)
    ours = loss.loss_from_targets(x, t)
    expected = _loss_by_definition(x, t, w, 1 / B if reduction == "image_mean" else 1.0, point_loss, beta)
    if beta > 0:  # the point errors straddle β: both branches of the smooth L1 are exercised
        px, _ = _points_by_definition(x.detach(), A)
        maps = t.dense()
        errors = (px - maps["tx"]).abs()[maps["coord_mask"].expand_as(px) > 0]
        assert (errors < beta).any() and (errors > beta).any()
    for k, e in zip(("loss", "loss_x", "loss_y", "loss_conf", "loss_cls"), expected):
        torch.testing.assert_close(ours[k], e, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(torch.autograd.grad(ours[k], x, retain_graph=True)[0],
                                   torch.autograd.grad(e, x, retain_graph=True)[0], rtol=1e-12, atol=1e-12)


def test_silencing_needs_points_beyond_the_first_few_and_works_across_image_chunks():
    """A prediction whose first 3 points are far off but whose other 6 sit on the object's scores
    6/9 > 0.6 and must be silenced; with one point fewer on target it must not. The batch is large
    enough for the screen to run in two chunks of images (40 × 16 objects × 845 predictions × 6 points
    > 2^21 distances), and the case sits in the last image."""
    B, A, C, S, N = 40, 5, 2, 13, 16
    loss = RegionLoss(num_classes=C, num_anchors=A)
    g = torch.Generator().manual_seed(3)
    targets = torch.full((B, N, 19), -1.0)
    targets[:, :, 0] = 0.0
    centre = torch.rand(B, N, 1, 2, generator=g) * 0.5 + 0.25
    targets[:, :, 1:] = (centre + (torch.rand(B, N, 9, 2, generator=g) - 0.5) * 0.1).reshape(B, N, 18)
    raw = torch.full((B, A, 19 + C, S, S), -20.0)  # every other prediction far away, left and above
    pts = targets[-1, 0, 1:].view(9, 2) * S  # object 0 of the last image, in grid units
    row, col = 2, 11  # a cell far from that object's centroid: not its responsible cell
    on_target = pts - torch.tensor([col, row], dtype=torch.float32)
    for n_on, expected in ((6, True), (5, False)):
        pred = on_target.clone()
        pred[: 9 - n_on] += 3.0  # the first points ~150 px off
        pred[0] = torch.logit(((pts[0] + (3.0 if n_on < 9 else 0.0)) % 1).clamp(1e-4, 1 - 1e-4))
        r = raw.clone()
        r[-1, 1, :18, row, col] = pred.flatten()
        t = loss.build_targets(r.reshape(B, -1, S, S), targets, (640, 480))
        assert bool(t.silenced[-1, 1, row, col]) is expected
        assert not bool(t.responsible[-1, 1, row, col])
