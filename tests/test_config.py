"""Every config of conf/ (and sweeps/) composes and resolves; the cheap ones instantiate."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import OmegaConf, open_dict

import singleshot6d.core.resolvers  # noqa: F401  (registers the config resolvers)
from singleshot6d.training.module import PoseModule
from singleshot6d.training.trainer import make_trainer

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
# groups chosen as a whole config (`group=option`); hydra/ and module/ are used as they are
GROUPS = ["object", "objects", "data", "data/augment", "model", "loss", "decode", "evaluation", "optim", "recipe",
          "trainer", "logger", "callbacks", "experiment", "debug"]
NEEDS = {"object=custom": ["object.name=myobj"], "experiment=custom_cpu": ["object.name=myobj"],
         "objects=custom": ["custom_objects=[mine,yours]"], "experiment=custom_multi_cpu": ["custom_objects=[mine,yours]"]}


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


@pytest.fixture(scope="module", autouse=True)
def _hydra_conf():
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        yield
    GlobalHydra.instance().clear()


def compose_cfg(config_name: str = "train", overrides: list[str] = (), tmp: Path | None = None):
    """Compose conf/<config_name> with the Hydra config (so ${hydra:…} resolves), paths under ``tmp``."""
    if not GlobalHydra.instance().is_initialized():
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            return compose_cfg(config_name, overrides, tmp)
    extra = [] if tmp is None else [f"paths.log_dir={tmp}/logs", f"paths.data_dir={tmp}/data",
                                    f"hydra.run.dir={tmp}/run", f"hydra.runtime.output_dir={tmp}/run"]
    cfg = compose(config_name, overrides=[*overrides, *extra], return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    return cfg


def resolved(cfg) -> dict:
    """The job config (without the hydra node) with every interpolation resolved."""
    job = cfg.copy()
    with open_dict(job):
        del job["hydra"]
    return OmegaConf.to_container(job, resolve=True, throw_on_missing=True)


@pytest.mark.parametrize("config_name", ["train", "eval"])
def test_defaults_compose_and_resolve(config_name, tmp_path):
    cfg = compose_cfg(config_name, tmp=tmp_path)
    container = resolved(cfg)
    assert container["objects"][0]["name"] == "duck"
    assert container["data"]["objects"] == ["duck"]
    assert container["module"]["optimizer"]["_target_"] == "torch.optim.Adam"  # the CPU demo recipe
    assert container["trainer"]["precision"] == "auto"  # by the hardware probe (test_hardware.py)


@pytest.mark.parametrize("group_option", [f"{g}={o}" for g in GROUPS for o in options(g)])
def test_every_option_composes(group_option, tmp_path):
    overrides = [group_option, *NEEDS.get(group_option, [])]
    if group_option.startswith(("debug=", "logger=", "callbacks=")):
        overrides.append("experiment=demo")
    cfg = compose_cfg("train", overrides, tmp=tmp_path)
    resolved(cfg)  # every interpolation resolves


@pytest.mark.parametrize("name", ["resolution", "confidence", "optuna", "slurm"])
def test_sweep_configs_compose(name, tmp_path):
    cfg = compose_with_sweeps(name, tmp_path)
    resolved(cfg)
    if name == "slurm":
        assert cfg.hydra.launcher._target_.endswith("SlurmLauncher")
    else:
        assert cfg.hydra.sweeper.params
    if name == "optuna":
        assert cfg.hydra.sweeper._target_.endswith("OptunaSweeper") and cfg.optimized_metric == "val/proj5_best"


def compose_with_sweeps(name: str, tmp: Path):
    """Compose a sweeps/ primary config with conf/ on the search path (as ``-cd sweeps`` with the scripts)."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(REPO / "sweeps"), version_base="1.3"):
        cfg = compose(name, overrides=[f"hydra.searchpath=[file://{CONF}]", f"paths.log_dir={tmp}",
                                       f"paths.data_dir={tmp}"], return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    return cfg


def test_paper_constants_are_keys(tmp_path):
    cfg = compose_cfg("train", ["experiment=linemod"], tmp=tmp_path)
    c = resolved(cfg)
    assert c["model"]["width"] == 1.0 and c["model"]["num_anchors"] == 1
    assert c["optim"]["optimizer"]["_target_"] == "torch.optim.SGD"
    assert c["optim"]["optimizer"]["lr"] == 1e-3
    assert c["optim"]["scheduler"]["step_size"] == 100 and c["optim"]["scheduler"]["gamma"] == 0.1
    assert c["loss"]["conf_threshold_px"] == 30.0 and c["loss"]["conf_sharpness"] == 2.0
    assert c["loss"]["weights"] == {"point": 1.0, "conf_object": 5.0, "conf_noobject": 0.1, "cls": 1.0}
    assert c["decode"]["neighbourhood"] is True and c["decode"]["neighbourhood_threshold"] == 0.5
    assert c["data"]["train_sizes"] == list(range(320, 609, 32))
    assert c["data"]["layout"] == "linemod" and c["objects"][0]["name"] == "ape"
    assert c["evaluation"]["proj_threshold_px"] == 5.0 and c["evaluation"]["add_fractions"][0] == 0.1


def test_occlusion_experiment_has_13_classes_and_5_anchors(tmp_path):
    cfg = compose_cfg("train", ["experiment=occlusion"], tmp=tmp_path)
    c = resolved(cfg)
    names = [o["name"] for o in c["objects"]]
    assert names[:3] == ["ape", "benchvise", "cam"] and len(names) == 13
    assert c["data"]["objects"] == names and set(c["data"]["symmetric"]) == {"eggbox", "glue"}
    assert c["data"]["layout"] == "occlusion" and c["data"]["augment"]["paste_max"] == 3
    assert c["model"]["num_anchors"] == 5 and len(c["model"]["anchors"]) == 5
    assert c["data"]["diameters"]["iron"] == pytest.approx(0.303153)


PAPER_JITTER = {"hue": 0.1, "saturation": 1.5, "exposure": 1.5, "scale_jitter": 0.2, "translate_jitter": 0.2}
NO_JITTER = {"hue": 0.0, "saturation": 1.0, "exposure": 1.0, "scale_jitter": 0.0, "translate_jitter": 0.0}


@pytest.mark.parametrize("overrides, jitter", [
    ([], NO_JITTER),  # the CPU demo recipe picks data/augment=none
    (["data=linemod"], PAPER_JITTER),
    (["recipe=paper"], PAPER_JITTER),
    (["data=linemod", "recipe=synthetic"], NO_JITTER),
    (["data=linemod", "data/augment=none"], NO_JITTER),
    (["experiment=occlusion_synthetic"], NO_JITTER),
])
def test_the_recipe_picks_the_augmentation(overrides, jitter, tmp_path):
    augment = resolved(compose_cfg("train", overrides, tmp=tmp_path))["data"]["augment"]
    assert {k: augment[k] for k in jitter} == jitter
    assert augment["enabled"] is True and augment["background_prob"] == 1.0


def test_the_demo_caches_its_data_under_a_name_of_its_settings(tmp_path):
    data = resolved(compose_cfg("train", tmp=tmp_path))["data"]
    assert data["root"] == (f"{tmp_path}/data/synthetic/"
                            "duck_320x240_train1500_test200_seed0_multi0_span65-120_elev5-85_inplane45_v2")
    cfg = compose_cfg("train", ["experiment=occlusion_synthetic", "data.synthetic.seed=3"], tmp=tmp_path)
    data = resolved(cfg)["data"]
    assert data["root"].endswith("/duck-drill-bracket-camera_320x240_train500_test200_seed3_multi3_span65-120"
                                 "_elev5-85_inplane45_v2")
    assert data["augment"]["paste_max"] == 2


def test_the_input_size_is_the_explicit_one_then_the_test_size_then_the_training_size():
    from singleshot6d.model.yolo import DEFAULT_INPUT_SIZE, resolve_input_size

    assert resolve_input_size(320, 544, 416) == 320
    assert resolve_input_size(None, 544, 416) == 544
    assert resolve_input_size(None, None, 416) == 416
    assert resolve_input_size() == DEFAULT_INPUT_SIZE == 416
    with pytest.raises(ValueError, match="multiple of 32"):
        resolve_input_size(None, 500, 416)


def test_a_checkpoints_test_size_is_its_default_input_size(tmp_path):
    """Checkpoint.spec carries both sizes of the run's data settings; the test size wins."""
    from singleshot6d.model.checkpoint import Checkpoint
    from singleshot6d.model.yolo import resolve_input_size

    entry = {"objects": [{"cls": 0, "name": "duck", "control_points": np.zeros((9, 3)).tolist()}],
             "num_classes": 1, "num_anchors": 1, "width": 0.125}
    ckpt = tmp_path / "sized.ckpt"
    torch.save({"singleshot6d": entry, "state_dict": {}, "datamodule_hyper_parameters": {"input_size": 256, "test_size": 320}}, ckpt)
    spec = Checkpoint(ckpt).spec()
    assert (spec.input_size, spec.test_size) == (256, 320)
    assert resolve_input_size(None, spec.test_size, spec.input_size) == 320


def test_old_checkpoints_data_settings_are_evaluated_under_the_new_names(tmp_path):
    """A checkpoint written before data.input_size and the synthetic/augment/loader groups: eval.py
    rebuilds its datamodule from the stored flat hyper-parameters, migrated in one place."""
    from singleshot6d.model.checkpoint import Checkpoint, migrate_data_hparams
    from singleshot6d.tasks.evaluate import data_config

    old = {"root": str(tmp_path / "syn"), "layout": "synthetic", "objects": ["duck"], "class_indices": [0],
           "synthetic_num_train": 3, "synthetic_num_test": 2, "synthetic_image_size": [160, 120],
           "synthetic_pose": {"span_px": [65, 120], "inplane_deg": 30}, "background_dir": None, "augment": True,
           "hue": 0.0, "saturation": 1.0, "paste_max": 0, "batch_size": 2, "num_workers": 0, "pin_memory": True,
           "image_size": 256, "test_size": None, "seed": 5}
    ckpt = tmp_path / "old.ckpt"
    torch.save({"datamodule_hyper_parameters": old}, ckpt)
    stored = Checkpoint(ckpt).data
    assert stored == {"root": old["root"], "layout": "synthetic", "objects": ["duck"], "class_indices": [0],
                      "synthetic": {"num_train": 3, "num_test": 2, "image_size": [160, 120],
                                    "pose": {"span_px": [65, 120], "inplane_deg": 30}},
                      "augment": {"background_dir": None, "enabled": True, "hue": 0.0, "saturation": 1.0,
                                  "paste_max": 0},
                      "loader": {"batch_size": 2, "num_workers": 0, "pin_memory": True},
                      "input_size": 256, "test_size": None, "seed": 5}
    assert migrate_data_hparams(stored) == stored  # today's names come back as they are
    data, origin = data_config(compose_cfg("eval", ["ckpt_path=x"], tmp=tmp_path), stored)
    assert origin == "the checkpoint's training run"
    dm = instantiate(data)
    assert dm.hparams.input_size == 256 and dm.synthetic.num_train == 3 and dm.synthetic.pose["inplane_deg"] == 30
    augmentation = dm.augment.augmentation
    assert augmentation.hue == 0.0 and augmentation.scale_jitter == 0.2  # absent then: the default
    assert dm.loader.batch_size == 8 and dm.loader.num_workers == 1  # the eval config's loader, not the run's


def test_custom_object_needs_a_name(tmp_path):
    cfg = compose_cfg("train", ["object=custom", "data=bop", "object.obj_id=3", "object.name=part"], tmp=tmp_path)
    c = resolved(cfg)
    assert c["data"]["objects"] == ["part"] and c["data"]["obj_ids"] == [3]
    cfg = compose_cfg("train", ["object=custom"], tmp=tmp_path)
    with pytest.raises(Exception, match="name"):
        resolved(cfg)


def test_run_dirs_are_new_per_run():
    hydra_cfg = OmegaConf.to_container(OmegaConf.load(CONF / "hydra" / "default.yaml"))  # unresolved
    assert hydra_cfg["run"]["dir"].endswith("/runs/${now:%Y-%m-%d_%H-%M-%S_%f}")  # to the microsecond
    assert hydra_cfg["sweep"]["dir"].endswith("/multiruns/${now:%Y-%m-%d_%H-%M-%S_%f}")


def test_cheap_configs_instantiate(tmp_path):
    cfg = compose_cfg("train", ["model=tiny"], tmp=tmp_path)
    callbacks = [instantiate(c) for c in cfg.callbacks.values()]
    assert {type(c).__name__ for c in callbacks} == {"ResumableModelCheckpoint", "LearningRateMonitor", "TQDMProgressBar"}
    loggers = [instantiate(c) for c in cfg.logger.values()]  # WandbLogger starts no run until used
    assert {type(lg).__name__ for lg in loggers} == {"CSVLogger", "WandbLogger"}
    assert cfg.logger.wandb.offline is True
    dm = instantiate(cfg.data)
    assert dm.layout == "synthetic"
    module = instantiate(cfg.module)
    assert isinstance(module, PoseModule) and module.net.width == 0.125
    opt = module.configure_optimizers()
    assert isinstance(opt["optimizer"], torch.optim.Adam)
    trainer = make_trainer(cfg.trainer, callbacks=[], logger=False)
    assert trainer.precision in ("bf16-mixed", "32-true")  # auto: which one is test_hardware.py's


def test_tensorboard_logger_instantiates(tmp_path):
    pytest.importorskip("tensorboard")
    cfg = compose_cfg("train", ["logger=tensorboard"], tmp=tmp_path)
    assert {type(instantiate(c)).__name__ for c in cfg.logger.values()} == {"CSVLogger", "TensorBoardLogger"}
