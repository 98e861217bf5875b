"""Predict 6D poses on unlabelled images, a video or a webcam: ``python predict.py ckpt_path=… input=…``
(conf/predict.yaml, docs/predict.md)."""
import hydra
from omegaconf import DictConfig

import singleshot6d.train  # noqa: F401 - registers the config resolvers the object configs use
from singleshot6d.inference import run_predict


@hydra.main(version_base="1.3", config_path="conf", config_name="predict")
def main(cfg: DictConfig) -> dict:
    return run_predict(cfg)


if __name__ == "__main__":
    main()
