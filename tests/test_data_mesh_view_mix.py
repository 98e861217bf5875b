"""data.mesh_views: views rendered from the dataset's own mesh, mixed into the training set."""
import pytest

from conftest import small_duck_set
from singleshot6d.data.datamodule import PoseDataModule
from singleshot6d.core.errors import ConfigError


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    return small_duck_set(tmp_path_factory.mktemp("real"), num_train=8, num_test=2)


def _datamodule(real, cache, mix=0.5):
    return PoseDataModule(root=str(real["root"] / "linemod"), layout="linemod", objects=["duck"], obj_ids=[7],
                          camera=str(real["camera"]), input_size=128, train_sizes=[128],
                          mesh_views={"mix": mix, "cache_dir": str(cache)}, loader={"batch_size": 4})


def test_views_are_mixed_into_training_only_and_cached(real, tmp_path):
    dm = _datamodule(real, tmp_path / "views")
    dm.setup()
    photos = [r for r in dm.records["train"] if str(real["root"]) in r.image_path]
    views = [r for r in dm.records["train"] if str(tmp_path / "views") in r.image_path]
    assert len(photos) == 8 and len(views) == 8  # mix 0.5: as many views as photos
    assert all(o.cls == 0 and o.obj_id == 7 for r in views for o in r.objects)
    assert all(str(tmp_path / "views") not in r.image_path for r in dm.records["val"] + dm.records["test"])
    assert (views[0].K == photos[0].K).all() and views[0].objects[0].mask_path  # masks: backgrounds replaced
    batch = next(iter(dm.train_dataloader()))
    assert batch["image"].shape[-2:] == (128, 128)
    folder = next((tmp_path / "views").iterdir())
    stamp = {p: p.stat().st_mtime_ns for p in folder.rglob("*.jpg")}
    again = _datamodule(real, tmp_path / "views")
    again.setup()  # the same settings: the rendered views are reused, nothing is written again
    assert len(again.records["train"]) == 16
    assert {p: p.stat().st_mtime_ns for p in folder.rglob("*.jpg")} == stamp


def test_no_views_without_mix_and_no_mix_outside_real_layouts(real, tmp_path):
    dm = _datamodule(real, tmp_path / "views", mix=0.0)
    dm.setup()
    assert len(dm.records["train"]) == 8 and not (tmp_path / "views").exists()
    with pytest.raises(ConfigError, match="data.mesh_views.mix=0.5: .*linemod and bop layouts"):
        PoseDataModule(layout="synthetic", mesh_views={"mix": 0.5})
    with pytest.raises(ConfigError, match=r"in \[0, 1\)"):
        PoseDataModule(layout="linemod", mesh_views={"mix": 1.0})
    with pytest.raises(ConfigError, match="did you mean data.mesh_views.mix"):
        PoseDataModule(layout="linemod", mesh_views={"mixx": 0.5})
