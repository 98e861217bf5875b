"""The trunk's chunked pretraining: each chunk's plan (seed, camera, start weights, schedule), two tiny
chunks end to end through the command line (kept weights, log, curve, ship), and the 223-object set."""
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from singleshot6d.benchmarks import trunk
from singleshot6d.core.families import form_kind, is_symmetric_builtin
from singleshot6d.data.meshes import builtin_mesh
from singleshot6d.data.poses import look_at_rotation
from singleshot6d.data.render import RenderMesh, render
from singleshot6d.geometry import diameter


def test_chunk_plans_continue_one_schedule(tmp_path):
    log = {"format": trunk.LOG_FORMAT, "chunks": []}
    first = trunk.plan_chunk(tmp_path, log, 120, False, tmp_path / "logs")
    assert first.index == 1 and first.init_weights is None
    assert "experiment=trunk_long" in first.overrides and "data.synthetic.seed=1" in first.overrides
    assert not any(o.startswith(("model.init_weights=", "optim=", "loss.pretrain_epochs=")) for o in first.overrides)
    log["chunks"].append({"index": 1, "file": "chunk_01.pt", "cooldown": False})
    second = trunk.plan_chunk(tmp_path, log, 60, True, tmp_path / "logs", ("data.loader.num_workers=2",))
    assert second.init_weights == str(tmp_path / "chunk_01.pt")
    assert {"loss.pretrain_epochs=0", "optim=adam_cosine", "trainer.budget_minutes=60",
            "data.synthetic.seed=2", "data.loader.num_workers=2"} <= set(second.overrides)
    assert second.camera != first.camera  # each chunk its own camera
    log["chunks"].append({"index": 2, "file": "chunk_02.pt", "cooldown": True})
    with pytest.raises(ValueError, match="last"):
        trunk.plan_chunk(tmp_path, log, 60, False, tmp_path / "logs")


def test_a_pretraining_continued_from_a_trunk_records_where_it_started(tmp_path):
    start = tmp_path / "trunk.pt"
    torch.save({"stage1.0.conv.weight": torch.zeros(1)}, start)
    log = trunk.begin_log(tmp_path, trunk.read_log(tmp_path), None, trunk.Start(start, 1.75))
    assert log["experiment"] == trunk.EXPERIMENT and log["start"]["hours"] == 1.75
    assert log["start"]["sha256"] == hashlib.sha256(start.read_bytes()).hexdigest()
    first = trunk.plan_chunk(tmp_path, log, 90, False, tmp_path / "logs")
    assert f"experiment={trunk.EXPERIMENT}" in first.overrides and first.init_weights == str(start)
    assert {f"model.init_weights={start}", "loss.pretrain_epochs=0"} <= set(first.overrides)
    log["chunks"].append({"index": 1, "file": "chunk_01.pt", "cooldown": False, "train_hours": 1.5, "steps": 10,
                          "processor": "cpu", "budget_minutes": 90, "validations": [{"step": 10, "proj5": 1.0}]})
    assert trunk.plan_chunk(tmp_path, log, 90, False, tmp_path / "logs").init_weights == str(tmp_path / "chunk_01.pt")
    assert [p["hours"] for p in trunk.curve(log)] == [3.25]  # counted from the start trunk's hours
    assert "from " in trunk.status(log).splitlines()[0] and "(1.75 h)" in trunk.status(log).splitlines()[0]
    with pytest.raises(ValueError, match="first chunk"):
        trunk.begin_log(tmp_path, log, None, trunk.Start(start, 1.75))
    with pytest.raises(ValueError, match="experiment=trunk_continue, not trunk_long"):
        trunk.begin_log(tmp_path, log, "trunk_long", None)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        trunk.begin_log(tmp_path / "new", trunk.read_log(tmp_path / "new"), None,
                        trunk.Start(tmp_path / "missing.pt", 1))


def test_a_log_that_names_no_experiment_is_the_pretraining_from_scratch():
    log = json.loads((trunk.SCRATCH_DIR / "log.json").read_text())
    assert "experiment" not in log and trunk.log_experiment(log) == "trunk_long" and trunk.start_hours(log) == 0
    assert trunk.plan_chunk(trunk.SCRATCH_DIR, log, 90, True, Path("logs")).overrides[0] == "experiment=trunk_long"


def test_the_continued_pretraining_keeps_the_objects_and_changes_the_conditions():
    from hydra import compose, initialize_config_dir

    import singleshot6d.core.resolvers  # noqa: F401  (registers ${s6d.…})

    with initialize_config_dir(config_dir=str(Path(trunk.__file__).parents[1] / "conf"), version_base="1.3"):
        long, cont, cool = (compose("train", overrides=o) for o in (
            ["experiment=trunk_long"], ["experiment=trunk_continue"],
            ["experiment=trunk_continue", "optim=adam_cosine"]))
    assert cont.objects == long.objects and cont.data.synthetic.num_train == long.data.synthetic.num_train
    assert list(cont.data.synthetic.pose.span_px) == [30, 300] and not cont.data.synthetic.pose.span_log
    assert cont.data.synthetic.pose.margin == 0.3 and cont.data.augment.occluder_max == 0
    for cfg in (cont, cool):  # the cooldown keeps the decoupled weight decay
        assert cfg.optim.optimizer._target_ == "torch.optim.AdamW" and cfg.optim.optimizer.weight_decay > 0
    assert cool.optim.scheduler is not None and cont.optim.scheduler is None


def test_chunk_cameras_cycle_and_differ():
    cameras = [trunk.chunk_camera(k) for k in range(1, len(trunk.CAMERAS) + 2)]
    assert cameras[0] == cameras[len(trunk.CAMERAS)]
    assert len(set(cameras[: len(trunk.CAMERAS)])) == len(trunk.CAMERAS)
    fx = [c[0] for c in cameras]
    assert min(fx) < 0.75 * fx[0] and max(fx) > 1.35 * fx[0]


def test_curve_spreads_each_chunk_over_its_hours():
    log = {"chunks": [
        {"index": 1, "train_hours": 2.0, "budget_minutes": 120, "steps": 100,
         "validations": [{"step": 50, "proj5": 0.1}, {"step": 100, "proj5": 0.2}]},
        {"index": 2, "train_hours": None, "budget_minutes": 60, "steps": 40,
         "validations": [{"step": 20, "proj5": 0.3}]}]}
    assert [round(p["hours"], 6) for p in trunk.curve(log)] == [1.0, 2.0, 2.5]


def test_the_trunk_objects_are_many_varied_and_some_symmetric():
    from hydra import compose, initialize_config_dir

    import singleshot6d.core.resolvers  # noqa: F401  (registers ${s6d.…})

    with initialize_config_dir(config_dir=str(Path(trunk.__file__).parents[1] / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["experiment=trunk_long"])
    names = [o.name for o in cfg.objects]
    assert len(names) == len(set(names)) >= 200 and "duck" not in names and "pybullet_duck" not in names
    symmetric = {o.name for o in cfg.objects if o.symmetric}
    assert symmetric == {n for n in names if is_symmetric_builtin(n)} and len(symmetric) >= 20
    extents = np.array([np.sort(np.ptp(builtin_mesh(f"form_{n}").vertices, axis=0)) for n in range(10)])
    flat, long = extents[0], extents[1]
    assert form_kind(0) == "flat" and flat[0] < 0.2 * flat[2]
    assert form_kind(1) == "long" and long[1] < 0.4 * long[2]
    sizes = [diameter(builtin_mesh(f"form_{n}").vertices) for n in range(20)]
    assert min(sizes) < 0.06 and max(sizes) > 0.2  # 3–30 cm largest sides


def test_symmetric_forms_are_symmetric_about_z():
    mesh = builtin_mesh("form_3")
    assert is_symmetric_builtin("form_3") and not is_symmetric_builtin("form_4") and not is_symmetric_builtin("shape_3")
    K = np.array([[200.0, 0, 64], [0, 200.0, 64], [0, 0, 1]])

    def silhouette(name, azimuth):
        m = builtin_mesh(name)
        t = np.array([0.0, 0.0, 3.5 * diameter(m.vertices)])
        return render([RenderMesh.from_mesh(m)], [(look_at_rotation(azimuth, 0.4, 0.0), t)], K, (128, 128)).full_masks[0]

    def iou(a, b):
        return (a & b).sum() / (a | b).sum()

    for name, symmetric in (("form_3", True), ("form_8", True), ("form_4", False), ("form_1", False)):
        assert is_symmetric_builtin(name) is symmetric
        views = [silhouette(name, a) for a in (0.3, 0.3 + np.pi / 2, 2.3)]
        if symmetric:  # the same outline from every side
            assert iou(views[0], views[1]) > 0.99 and iou(views[0], views[2]) > 0.97
        else:
            assert min(iou(views[0], views[1]), iou(views[0], views[2])) < 0.9


def test_status_names_each_chunk_and_its_last_validation_in_percent():
    log = {"chunks": [{"index": 1, "file": "chunk_01.pt", "train_hours": 1.42, "steps": 17840, "cooldown": False,
                       "processor": "AMD EPYC, avx2, 2 cores",
                       "validations": [{"proj5": 3.1}, {"proj5": 15.7, "proj_auc": 53.2, "proj_err_median_px": 43.2}]}]}
    lines = trunk.status(log).splitlines()
    assert lines[0] == "1 chunk(s) of experiment=trunk_long, from scratch"
    assert "chunk_01.pt  1.42 h  17840 steps" in lines[1]
    assert "proj5 15.7 %  AUC 53.2 %  median 43.2 px" in lines[1]


@pytest.mark.slow
def test_two_chunks_end_to_end(tmp_path, monkeypatch):
    tiny = ["trunk_shapes={shape: 1, form: 2}", "data.synthetic.num_train=3", "data.synthetic.num_test=1",
            "trainer.max_epochs=1", "trainer.check_val_every_n_epoch=1", "data.train_sizes=[96]", "data.input_size=96", "logger=csv",
            f"paths.data_dir={tmp_path / 'data'}"]
    chunks = tmp_path / "chunks"
    monkeypatch.chdir(tmp_path)
    for _ in range(2):
        assert trunk.main(["--dir", str(chunks), "next", "--minutes", "5", *tiny]) == 0
    log = json.loads((chunks / "log.json").read_text())
    assert log["experiment"] == trunk.EXPERIMENT and log["start"] is None  # a new folder, from scratch
    one, two = log["chunks"]
    assert (one["index"], two["index"]) == (1, 2) and one["init_weights"] is None and two["init_weights"] == "chunk_01.pt"
    assert "model.init_weights=" in two["command"] and one["validations"] and two["validations"]
    assert str(tmp_path) not in two["command"] + two["run_dir"]  # paths as seen from the working directory
    assert one["camera"] != two["camera"] and two["steps"] >= 1 and two["commit"] is not None
    weights = torch.load(chunks / "chunk_02.pt")
    assert weights and all(v.dtype == torch.float16 for v in weights.values() if v.is_floating_point())
    assert any(k.startswith("head") for k in weights)  # the whole network: the next chunk continues its head
    assert trunk.main(["--dir", str(chunks), "plot", "--out", str(tmp_path / "curve.png")]) == 0
    assert (tmp_path / "curve.png").stat().st_size > 10_000
    monkeypatch.setattr(trunk, "PACKAGED_DIR", tmp_path / "weights")
    (tmp_path / "weights").mkdir()
    assert trunk.main(["--dir", str(chunks), "ship"]) == 0
    provenance = json.loads((tmp_path / "weights" / "trunk_w0.25.json").read_text())
    assert provenance["shipped_from"] == "chunk_02.pt" and len(provenance["chunks"]) == 2
    with pytest.raises(FileExistsError, match="--replace"):
        trunk.main(["--dir", str(chunks), "ship"])


def test_shipping_over_the_start_trunk_keeps_a_copy_that_the_provenance_names(tmp_path, monkeypatch):
    monkeypatch.setattr(trunk, "PACKAGED_DIR", tmp_path / "weights")
    packaged = tmp_path / "weights" / "trunk_w0.25.pt"
    packaged.parent.mkdir()
    torch.save({"stage1.0.conv.weight": torch.ones(2)}, packaged)
    started = packaged.read_bytes()
    chunks = tmp_path / "chunks"
    log = trunk.begin_log(chunks, trunk.read_log(chunks), None, trunk.Start(packaged, 1.75))
    chunks.mkdir()
    torch.save({"stage1.0.conv.weight": torch.full((2,), 3.0), "head.weight": torch.zeros(1)}, chunks / "chunk_01.pt")
    log["chunks"].append({"index": 1, "file": "chunk_01.pt", "cooldown": True, "train_hours": 1.5})
    (chunks / "log.json").write_text(json.dumps(log))
    out = trunk.ship(chunks, trunk.read_log(chunks), replace=True)
    copy = chunks / trunk.START_COPY
    assert copy.read_bytes() == started  # the start's weights survive the replacement, byte for byte
    assert torch.load(out)["stage1.0.conv.weight"].tolist() == [3.0, 3.0]  # the chunk's trunk, head left out
    assert set(torch.load(out)) == {"stage1.0.conv.weight"}
    kept = trunk.read_log(chunks)["start"]
    assert kept["file"] == str(copy) and kept["copied_from"] == str(packaged) and kept["sha256"] == log["start"]["sha256"]
    provenance = json.loads(packaged.with_suffix(".json").read_text())
    assert provenance["start"] == kept and provenance["train_hours"] == 3.25
    trunk.ship(chunks, trunk.read_log(chunks), replace=True)  # shipping again: the copy already holds the start
    assert copy.read_bytes() == started
    copy.write_bytes(b"something else")
    packaged.write_bytes(started)
    with pytest.raises(FileExistsError, match="start.pt exists"):  # nothing is overwritten
        trunk.ship(chunks, trunk.read_log(chunks), replace=True)
