"""predict.py / singleshot6d.predict: unlabelled images, video, camera files, backends, outputs.

A tiny random width-1/8 network (a PoseModule checkpoint, and the same weights as a darknet file)
on a few synthetic images (D's generator, 160×120); nothing is trained. With detection_threshold 0
the decoder always returns the best cell, so every image has one detection to compare.
"""
from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

import singleshot6d.core.resolvers  # noqa: F401 - registers the config resolvers
from singleshot6d import predict
from singleshot6d.predict import cli as predict_cli, sources as predict_sources
from singleshot6d.data.meshes import builtin_mesh
from singleshot6d.geometry import LINEMOD_K, ObjectModel, camera_matrix, project
from singleshot6d.predict import (Camera, CameraFileError, Checkpoint, Predictor, TorchBackend, UnreadableImageError,
                                    camera_from_dict, load_camera, open_source, preprocess, read_image, run_predict)
from singleshot6d.core.bop_csv import read_bop_csv
from singleshot6d.model import save_darknet_weights
from singleshot6d.model.checkpoint import ObjectInfo
from singleshot6d.training.module import PoseModule

from conftest import small_duck_set

REPO = Path(__file__).resolve().parents[1]
SIZE = (160, 120)
INPUT = 128


pytestmark = pytest.mark.usefixtures("torch_one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A few synthetic 160×120 images of the built-in duck and their camera (BOP camera.json)."""
    return small_duck_set(tmp_path_factory.mktemp("predict") / "syn", num_train=1, num_test=3, size=SIZE)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A randomly initialised width-1/8 PoseModule checkpoint and its darknet .weights twin."""
    folder = tmp_path_factory.mktemp("models")
    torch.manual_seed(0)
    module = PoseModule(objects=[{"name": "duck"}], net={"width": 0.125}, loss={})
    module.metadata = [ObjectInfo.of(ObjectModel.from_mesh("duck", 0, builtin_mesh("duck"))).to_dict()]
    checkpoint = {"state_dict": module.state_dict()}
    module.on_save_checkpoint(checkpoint)  # the "singleshot6d" metadata entry, as Lightning saves it
    torch.save(checkpoint, folder / "tiny.ckpt")
    save_darknet_weights(module.net, folder / "tiny.weights")
    save_darknet_weights(module.net, folder / "trunk.weights", num_layers=18)
    return {"ckpt": folder / "tiny.ckpt", "weights": folder / "tiny.weights",
            "trunk": folder / "trunk.weights", "net": module.net.eval(), "folder": folder}


def _network_and_spec(path):
    checkpoint = Checkpoint(path)
    spec = checkpoint.spec()
    return checkpoint.network(), spec


def predict_cfg(out_dir: Path, *overrides: str):
    """The composed conf/predict.yaml with the run directory at ``out_dir``."""
    with initialize_config_dir(version_base="1.3", config_dir=str(REPO / "conf")):
        return compose("predict", overrides=[f"paths.root_dir={out_dir.parent}", f"paths.output_dir={out_dir}",
                                             f"input_size={INPUT}", *overrides])


def load_records(out_dir: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted((out_dir / "predictions").glob("*.json"))}


# ------------------------------------------------------------------------------------------ camera

def test_camera_file_formats(tmp_path, data):
    K = camera_matrix(500.0, 510.0, 320.5, 240.25)
    (tmp_path / "f.json").write_text(json.dumps({"fx": 500, "fy": 510, "cx": 320.5, "cy": 240.25}))
    (tmp_path / "k.json").write_text(json.dumps({"K": K.tolist(), "width": 640, "height": 480}))
    (tmp_path / "flat.json").write_text(json.dumps({"cam_K": K.reshape(-1).tolist()}))
    for name in ("f", "k", "flat"):
        cam = load_camera(tmp_path / f"{name}.json")
        np.testing.assert_array_equal(cam.K, K)
    assert load_camera(tmp_path / "k.json").image_size == (640, 480)
    assert load_camera(tmp_path / "f.json").image_size is None
    # the generator's BOP camera.json (fx, fy, cx, cy, width, height, depth_scale) is accepted as is
    cam = load_camera(data["camera"])
    manifest = json.loads((data["root"] / "manifest.json").read_text())
    np.testing.assert_allclose(cam.K, manifest["K"])
    assert cam.image_size == SIZE
    # the camera as a config mapping: camera="{fx: 500, fy: 510, cx: 320.5, cy: 240.25}"
    cfg = predict_cfg(tmp_path / "run", "camera={fx: 500, fy: 510, cx: 320.5, cy: 240.25}")
    np.testing.assert_array_equal(predict.camera_from_config(cfg.camera).K, K)
    with pytest.raises(CameraFileError, match="camera= in the config: .*missing cy"):
        predict.camera_from_config({"fx": 1, "fy": 1, "cx": 0})
    np.testing.assert_array_equal(predict.camera_from_config(None).K, LINEMOD_K)


@pytest.mark.parametrize("content, message", [
    ("{not json", "not valid JSON"),
    ("[1, 2, 3]", "expected a JSON object"),
    ('{"fx": 500, "fy": 500, "cx": 320}', "missing cy"),
    ('{"fx": -500, "fy": 500, "cx": 320, "cy": 240}', "focal lengths must be positive"),
    ('{"fx": "abc", "fy": 500, "cx": 320, "cy": 240}', "must be numbers"),
    ('{"fx": NaN, "fy": 500, "cx": 320, "cy": 240}', "non-finite"),
    ('{"K": [[500, 0, 320], [0, 500, 240]]}', "3×3"),
    ('{"K": [[500, 0, 320], [0, 500, 240], [0, 1, 1]]}', "last row [0, 0, 1]"),
    ('{"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640}', "'width' and 'height' must both"),
])
def test_camera_file_errors_name_the_file(tmp_path, content, message):
    path = tmp_path / "camera.json"
    path.write_text(content)
    with pytest.raises(CameraFileError) as err:
        load_camera(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_camera_missing_file_and_size_mismatch(tmp_path):
    with pytest.raises(CameraFileError, match="camera file not found: .*nope.json"):
        load_camera(tmp_path / "nope.json")
    cam = camera_from_dict({"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 640, "height": 480}, source="cam.json")
    cam.check_image((640, 480), "a.png")
    with pytest.raises(ValueError, match=r"b.png: image is 320×240 px but the camera \(cam.json\)"):
        cam.check_image((320, 240), "b.png")
    assert predict.camera_size_warning(predict.default_camera(), (320, 240))
    assert predict.camera_size_warning(predict.default_camera(), (640, 480)) is None


# ------------------------------------------------------------------------------------------ sources

def test_directory_source_is_sorted_and_lists_other_files(tmp_path, data, caplog):
    image = read_image(data["files"][0])
    for name in ("img10.png", "img2.png", "img1.jpg", "img1.png"):
        cv2.imwrite(str(tmp_path / name), image[..., ::-1])
    (tmp_path / "notes.txt").write_text("x")
    with caplog.at_level(logging.INFO, logger="singleshot6d.predict"):
        source = open_source(tmp_path)
    assert "notes.txt" in caplog.text
    frames = list(source)
    assert [Path(f.path).name for f in frames] == ["img1.jpg", "img1.png", "img2.png", "img10.png"]
    assert [f.name for f in frames] == ["img1_jpg", "img1_png", "img2", "img10"]  # unique output names
    assert [f.index for f in frames] == [0, 1, 2, 3] and frames[2].size == SIZE
    np.testing.assert_array_equal(frames[2].image, image)  # RGB, as read_image
    assert len(open_source(tmp_path, max_frames=2)) == 2


def test_bad_inputs_are_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="input not found: .*missing"):
        open_source(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no images"):
        open_source(tmp_path / "empty")
    with pytest.raises(ValueError, match="webcam:N"):
        open_source("webcam:front")
    (tmp_path / "broken.mp4").write_bytes(b"not a video")
    with pytest.raises(ValueError, match="cannot open video .*broken.mp4|no frame could be decoded"):
        list(open_source(tmp_path / "broken.mp4"))


def test_unreadable_image_is_an_error_or_counted(tmp_path, data, caplog):
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), read_image(data["files"][0]))
    (folder / "b.png").write_bytes(b"\x89PNG garbage")
    cv2.imwrite(str(folder / "c.png"), read_image(data["files"][1]))
    with pytest.raises(UnreadableImageError, match=r"cannot read image .*b\.png"):
        list(open_source(folder))
    source = open_source(folder, skip_unreadable=True)
    with caplog.at_level(logging.WARNING):
        names = [f.name for f in source]
    assert names == ["a", "c"] and source.skipped == [str(folder / "b.png")]
    assert "b.png" in caplog.text


# ------------------------------------------------------------------------------------------ preprocessing

def test_preprocess_is_the_evaluation_pipeline(data):
    """Same tensor as D's test dataloader gives the network for the same image."""
    from singleshot6d.data.datamodule import PoseDataModule

    dm = PoseDataModule(root=str(data["root"] / "linemod"), layout="linemod", objects=["duck"],
                        input_size=INPUT, loader=dict(batch_size=1), augment=dict(enabled=False),
                        camera=str(data["camera"]))
    dm.setup("test")
    batch = next(iter(dm.test_dataloader()))
    x = preprocess([read_image(batch["meta"][0]["path"])], INPUT)
    assert x.dtype == torch.float32 and x.shape == (1, 3, INPUT, INPUT)
    torch.testing.assert_close(x, batch["image"], rtol=0, atol=0)
    with pytest.raises(ValueError, match="multiple of 32"):
        preprocess([read_image(data["files"][0])], 100)


# ------------------------------------------------------------------------------------------ predict

def test_predict_folder_with_checkpoint(tmp_path, data, tiny):
    out = tmp_path / "run"
    summary = run_predict(predict_cfg(out, f"ckpt_path={tiny['ckpt']}", f"input={data['images']}",
                                      f"camera={data['camera']}"))
    n = len(data["files"])
    assert summary["frames"] == n and summary["detections"] == n and summary["skipped_unreadable"] == []
    records = load_records(out)
    assert sorted(records) == [p.stem for p in data["files"]]
    assert sorted(p.stem for p in (out / "overlays").glob("*.png")) == sorted(records)
    overlay = read_image(out / "overlays" / f"{data['files'][0].stem}.png")
    assert overlay.shape == (SIZE[1], SIZE[0], 3)
    assert (overlay != read_image(data["files"][0])).any()  # a cuboid was drawn

    # the records are the Predictor's output for the same images, through the backend that auto picks on
    # this processor kind (SINGLESHOT6D_CPU fakes it: bfloat16 on AMX, float32 elsewhere)
    cam = load_camera(data["camera"])
    predictor = Predictor.from_checkpoint(tiny["ckpt"], K=cam.K, input_size=INPUT)
    expected = predictor([read_image(p) for p in data["files"]])
    for path, dets in zip(data["files"], expected):
        rec = records[path.stem]
        assert rec["image"] == str(path) and (rec["width"], rec["height"]) == SIZE
        np.testing.assert_allclose(rec["K"], cam.K)
        (det,) = rec["detections"]
        assert det["cls"] == 0 and det["name"] == "duck" and det["obj_id"] == 0
        np.testing.assert_allclose(det["points"], dets[0].points, atol=1e-9)
        assert det["pnp_ok"] == dets[0].pnp_ok
        np.testing.assert_allclose(det["t"], dets[0].t, atol=1e-12)

    # the BOP CSV holds the same poses (t in mm in the file, metres once read)
    rows = read_bop_csv(out / "results.csv")
    ok = [p.stem for p in data["files"] if records[p.stem]["detections"][0]["pnp_ok"]]
    assert [r.im_id for r in rows] == [records[s]["im_id"] for s in ok]
    for r, stem in zip(rows, ok):
        np.testing.assert_allclose(r.t, records[stem]["detections"][0]["t"], atol=1e-6)
        np.testing.assert_allclose(r.R, records[stem]["detections"][0]["R"], atol=1e-8)

    # never over an earlier run
    with pytest.raises(FileExistsError, match="already holds prediction outputs"):
        run_predict(predict_cfg(out, f"ckpt_path={tiny['ckpt']}", f"input={data['images']}"))


def _head_for(points_px: np.ndarray, image_size: tuple[int, int], grid: int) -> torch.Tensor:
    """A raw head (1, 20, S, S) whose decoding gives exactly ``points_px`` (9,2) in one confident cell."""
    u = points_px / np.array(image_size, dtype=np.float64) * grid  # grid units
    i, j = (int(v) for v in np.floor(u[0]))
    offsets = u - [i, j]
    offsets[0] = np.log(offsets[0] / (1 - offsets[0]))  # the centroid goes through a sigmoid
    head = torch.zeros(1, 20, grid, grid, dtype=torch.float64)
    head[0, 18] = -20.0  # confidence off everywhere ...
    head[0, 18, j, i] = 20.0  # ... but in the centroid's cell
    head[0, :18, j, i] = torch.from_numpy(offsets.reshape(-1))
    return head.float()


def test_known_pose_comes_out_in_json_and_csv(tmp_path, data, tiny, monkeypatch):
    """A backend whose head encodes the projection of a known pose: predict.py must write that pose
    (metres in the JSON, mm in the BOP CSV) and the projected points (px of the original image)."""
    from singleshot6d.geometry import rotation_matrix

    cam = load_camera(data["camera"])
    points3d = Checkpoint(tiny["ckpt"]).spec().object_points[0]
    R = rotation_matrix([0.3, -1.0, 0.4], 0.7)
    t = np.array([0.02, -0.015, 0.6])
    points = project(points3d, cam.K, R, t)
    head = _head_for(points, SIZE, INPUT // 32)
    monkeypatch.setattr(predict_cli, "build_backend", lambda *a, **k: lambda x: head.expand(len(x), -1, -1, -1))
    out = tmp_path / "run"
    run_predict(predict_cfg(out, f"ckpt_path={tiny['ckpt']}", f"input={data['images']}",
                            f"camera={data['camera']}"))
    for rec in load_records(out).values():
        (det,) = rec["detections"]
        assert det["pnp_ok"] and det["score"] > 0.99
        np.testing.assert_allclose(det["points"], points, atol=1e-4)
        np.testing.assert_allclose(det["R"], R, atol=1e-5)
        np.testing.assert_allclose(det["t"], t, atol=1e-6)
    rows = read_bop_csv(out / "results.csv")
    assert len(rows) == len(data["files"])
    for row in rows:
        np.testing.assert_allclose(row.t, t, atol=1e-6)
        np.testing.assert_allclose(row.R, R, atol=1e-5)
    t_field = (out / "results.csv").read_text().splitlines()[1].split(",")[5]
    np.testing.assert_allclose([float(v) for v in t_field.split()], 1000 * t, atol=1e-3)  # mm in the file


def test_darknet_weights_give_the_checkpoint_predictions(tmp_path, data, tiny):
    image = str(data["files"][1])
    run_predict(predict_cfg(tmp_path / "ckpt", f"ckpt_path={tiny['ckpt']}", f"input={image}"))
    run_predict(predict_cfg(tmp_path / "dn", f"weights={tiny['weights']}", "model=tiny",
                            "object=builtin_duck", f"input={image}"))
    a, b = (load_records(tmp_path / d)[data["files"][1].stem]["detections"][0] for d in ("ckpt", "dn"))
    np.testing.assert_allclose(a["points"], b["points"], atol=1e-5)
    np.testing.assert_allclose(a["t"], b["t"], rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="18 of 23 layers"):
        run_predict(predict_cfg(tmp_path / "trunk", f"weights={tiny['trunk']}", "model=tiny", f"input={image}"))
    with pytest.raises(ValueError, match="object cat: no mesh"):
        run_predict(predict_cfg(tmp_path / "cat", f"weights={tiny['weights']}", "model=tiny", "object=cat",
                                f"input={image}"))


def test_control_points_from_config(data):
    builtin = predict.objects_from_config([{"name": "duck"}])[0].control_points
    manifest = json.loads((data["root"] / "manifest.json").read_text())
    obj_id = manifest["objects"][0]["obj_id"]
    linemod = predict.objects_from_config([{"name": "duck"}], meshes_from=data["root"] / "linemod")[0]
    bop = predict.objects_from_config([{"name": "duck", "obj_id": obj_id}], meshes_from=data["root"] / "bop")[0]
    mesh = predict.objects_from_config([{"name": "x", "mesh": str(data["root"] / "linemod/duck/duck.ply")}])[0]
    for got in (linemod.control_points, bop.control_points, mesh.control_points):
        np.testing.assert_allclose(got, builtin, atol=1e-5)  # meshes written as PLY (BOP in mm)
    assert bop.obj_id == obj_id and mesh.name == "x"
    given = predict.objects_from_config([{"name": "y", "control_points": builtin.tolist()}])[0]
    np.testing.assert_array_equal(given.control_points, builtin)
    with pytest.raises(ValueError, match="object y: control_points must be 9×3"):
        predict.objects_from_config([{"name": "y", "control_points": [[0, 0, 0]]}])
    with pytest.raises(ValueError, match="object cat: no mesh"):
        predict.objects_from_config([{"name": "cat"}])


def test_exactly_one_model_source(tmp_path, tiny, data):
    with pytest.raises(ValueError, match="exactly one of ckpt_path"):
        run_predict(predict_cfg(tmp_path / "none", f"input={data['images']}"))
    with pytest.raises(ValueError, match="exactly one of ckpt_path"):
        run_predict(predict_cfg(tmp_path / "two", f"ckpt_path={tiny['ckpt']}", f"weights={tiny['weights']}",
                                f"input={data['images']}"))
    with pytest.raises(ValueError, match="not a singleshot6d PoseModule checkpoint"):
        torch.save({"state_dict": {}}, tmp_path / "plain.ckpt")
        run_predict(predict_cfg(tmp_path / "plain", f"ckpt_path={tmp_path / 'plain.ckpt'}", f"input={data['images']}"))


def test_unreadable_image_in_a_run(tmp_path, data, tiny):
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "good.png"), read_image(data["files"][0]))
    (folder / "bad.jpg").write_bytes(b"")
    with pytest.raises(UnreadableImageError, match="bad.jpg"):
        run_predict(predict_cfg(tmp_path / "strict", f"ckpt_path={tiny['ckpt']}", f"input={folder}"))
    summary = run_predict(predict_cfg(tmp_path / "lenient", f"ckpt_path={tiny['ckpt']}", f"input={folder}",
                                      "skip_unreadable=true"))
    assert summary["frames"] == 1 and summary["skipped_unreadable"] == [str(folder / "bad.jpg")]
    assert json.loads((tmp_path / "lenient" / "summary.json").read_text())["skipped_unreadable"] == [
        str(folder / "bad.jpg")]


def test_predict_video(tmp_path, data, tiny):
    video = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, SIZE)
    assert writer.isOpened()
    for k in range(5):
        writer.write(cv2.imread(str(data["files"][k % len(data["files"])])))
    writer.release()
    out = tmp_path / "run"
    summary = run_predict(predict_cfg(out, f"ckpt_path={tiny['ckpt']}", f"input={video}",
                                      f"camera={data['camera']}", "batch_size=2"))
    assert summary["frames"] == 5 and summary["detections"] == 5
    assert sorted(load_records(out)) == [f"clip_{k:06d}" for k in range(5)]
    assert not (out / "overlays").exists()
    capture = cv2.VideoCapture(str(out / "clip_overlay.mp4"))
    frames = 0
    while capture.read()[0]:
        frames += 1
    capture.release()
    assert frames == 5
    assert int(cv2.VideoCapture(str(out / "clip_overlay.mp4")).get(cv2.CAP_PROP_FRAME_WIDTH)) == SIZE[0]


class FakeWebcam:
    """Stands in for ``cv2.VideoCapture(0)``: endless frames; Ctrl-C (KeyboardInterrupt) at ``interrupt_at``."""

    def __init__(self, frame_bgr: np.ndarray, interrupt_at: int | None = None):
        self.frame, self.interrupt_at, self.reads = frame_bgr, interrupt_at, 0

    def __call__(self, target):
        assert target == 0  # webcam:0 opens device 0
        return self

    def isOpened(self):
        return True

    def get(self, prop):
        return 0.0  # webcams report no frame count (and often no fps)

    def read(self):
        if self.reads == self.interrupt_at:
            raise KeyboardInterrupt
        self.reads += 1
        return True, self.frame.copy()

    def release(self):
        pass


@pytest.mark.parametrize("stop", ["max_frames", "ctrl_c"])
def test_webcam_stops_at_max_frames_or_ctrl_c(tmp_path, data, tiny, monkeypatch, stop):
    fake = FakeWebcam(cv2.imread(str(data["files"][0])), interrupt_at=3 if stop == "ctrl_c" else None)
    monkeypatch.setattr(predict_sources.cv2, "VideoCapture", fake)
    extra = ["max_frames=2"] if stop == "max_frames" else []
    out = tmp_path / "run"
    summary = run_predict(predict_cfg(out, f"ckpt_path={tiny['ckpt']}", "input=webcam:0", *extra))
    n = 2 if stop == "max_frames" else 3
    assert summary["frames"] == n and sorted(load_records(out)) == [f"webcam_{k:06d}" for k in range(n)]
    assert (out / "webcam_overlay.mp4").stat().st_size > 0 and (out / "results.csv").is_file()


def test_show_without_gui_says_so(tmp_path, data, tiny, caplog, monkeypatch):
    reason = predict.gui_unavailable_reason()
    if reason is None:
        pytest.skip("this OpenCV has a GUI and a display")
    with caplog.at_level(logging.WARNING, logger="singleshot6d.predict"):
        summary = run_predict(predict_cfg(tmp_path / "run", f"ckpt_path={tiny['ckpt']}",
                                          f"input={data['files'][0]}", "show=true"))
    assert summary["frames"] == 1
    assert "show=true: cannot open a window" in caplog.text and reason in caplog.text


def test_default_camera_warns_on_other_image_sizes(tmp_path, data, tiny, caplog):
    with caplog.at_level(logging.WARNING, logger="singleshot6d.predict"):
        run_predict(predict_cfg(tmp_path / "run", f"ckpt_path={tiny['ckpt']}", f"input={data['images']}"))
    assert caplog.text.count("default LINEMOD_K") == 1  # once per image size
    rec = next(iter(load_records(tmp_path / "run").values()))
    np.testing.assert_allclose(rec["K"], LINEMOD_K)


# ------------------------------------------------------------------------------------------ backends

def test_onnx_export_and_backend_match_pytorch(tmp_path, data, tiny):
    summary = run_predict(predict_cfg(tmp_path / "export", f"ckpt_path={tiny['ckpt']}", "export=onnx"))
    onnx = Path(summary["onnx"])
    assert onnx == tmp_path / "export" / "model.onnx" and onnx.with_suffix(".json").is_file()
    meta = json.loads(onnx.with_suffix(".json").read_text())
    assert meta["input_size"] == INPUT and meta["objects"][0]["name"] == "duck"

    cam = load_camera(data["camera"])
    images = [read_image(p) for p in data["files"]]
    net, spec = _network_and_spec(tiny["ckpt"])
    # a lower neighbourhood threshold makes the 3×3 averaging mix several cells: a stricter comparison
    options = {"detection_threshold": 0.0, "neighbourhood_threshold": 0.05}
    torch_dets = Predictor(TorchBackend(net), spec, cam.K, INPUT, options)(images)
    onnx_backend = predict.make_backend(onnx=onnx)
    onnx_dets = Predictor(onnx_backend, spec, cam.K, INPUT, options)(images)
    assert any(d[0].num_averaged > 1 for d in torch_dets)
    for a, b in zip(torch_dets, onnx_dets):
        assert len(a) == len(b) == 1 and a[0].cls == b[0].cls
        assert np.abs(a[0].points - b[0].points).max() < 0.1
        assert a[0].pnp_ok == b[0].pnp_ok

    # predict.py onnx=… reads the metadata beside the model (no object= needed) and the same poses come out
    run_predict(predict_cfg(tmp_path / "ckpt", f"ckpt_path={tiny['ckpt']}", f"input={data['images']}",
                            f"camera={data['camera']}"))
    run_predict(predict_cfg(tmp_path / "onnx", f"onnx={onnx}", f"input={data['images']}",
                            f"camera={data['camera']}", "object=cat"))
    ref, got = load_records(tmp_path / "ckpt"), load_records(tmp_path / "onnx")
    for stem in ref:
        a, b = ref[stem]["detections"][0], got[stem]["detections"][0]
        assert b["name"] == "duck"
        assert np.abs(np.array(a["points"]) - np.array(b["points"])).max() < 0.1


def test_fast_backend_matches_eager(tmp_path, data, tiny):
    images = [read_image(p) for p in data["files"]]
    net, spec = _network_and_spec(tiny["ckpt"])
    eager = Predictor(TorchBackend(net), spec, LINEMOD_K, INPUT)(images)
    fast_backend = predict.make_backend(net, fast=True, fast_dtype="float32")
    fast = Predictor(fast_backend, spec, LINEMOD_K, INPUT)(images)
    for a, b in zip(eager, fast):
        assert a[0].cls == b[0].cls and np.abs(a[0].points - b[0].points).max() < 0.1
    summary = run_predict(predict_cfg(tmp_path / "run", f"ckpt_path={tiny['ckpt']}", f"input={data['images']}",
                                      "fast=true"))
    assert summary["frames"] == len(images)


# ------------------------------------------------------------------------------------------ command line

def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", HYDRA_FULL_ERROR="1")
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_predict_command(tmp_path, data, tiny):
    """The real command line: Hydra composes conf/predict.yaml and writes into a new run directory."""
    result = _run([str(REPO / "predict.py"), f"ckpt_path={tiny['ckpt']}", f"input={data['images']}",
                   f"camera={data['camera']}", f"input_size={INPUT}", "threads=1"], tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = (tmp_path / "logs" / "predict" / "runs").iterdir()
    assert (run / "results.csv").is_file() and (run / "summary.json").is_file()
    assert len(list((run / "predictions").glob("*.json"))) == len(list((run / "overlays").glob("*.png"))) == 4
    assert "predict: 100%" in result.stderr  # tqdm progress


def test_benchmark_alias():
    import singleshot6d.benchmarks.__main__ as alias
    import singleshot6d.benchmarks.inference as bench

    assert alias.main is bench.main


@pytest.mark.slow
def test_checkpoint_of_a_tiny_training_run(tmp_path, data):
    """A checkpoint written by ``python train.py`` (2 steps, width 1/8) predicts without any dataset."""
    result = _run([str(REPO / "train.py"), "logger=csv", "model=tiny", "data.synthetic.num_train=4",
                   "data.synthetic.num_test=2", "data.synthetic.image_size=[160,120]", "data.input_size=64",
                   "data.train_sizes=[64]", "data.loader.batch_size=2", "data.loader.num_workers=0",
                   "trainer.max_epochs=1",
                   "+trainer.limit_train_batches=2", "+trainer.limit_val_batches=1",
                   "trainer.check_val_every_n_epoch=1", "test=false", f"hydra.run.dir={tmp_path / 'train'}"],
                  tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    ckpt = tmp_path / "train" / "checkpoints" / "last.ckpt"
    net, spec = _network_and_spec(ckpt)
    assert spec.input_size == 64 and spec.objects[0].name == "duck" and net.width == 0.125
    with initialize_config_dir(version_base="1.3", config_dir=str(REPO / "conf")):
        cfg = compose("predict", overrides=[f"paths.root_dir={tmp_path}", f"paths.output_dir={tmp_path / 'run'}",
                                            f"ckpt_path={ckpt}", f"input={data['images']}",
                                            f"camera={data['camera']}"])
    summary = run_predict(cfg)  # input_size from the checkpoint's datamodule (64)
    assert summary["frames"] == summary["detections"] == len(data["files"])
