"""Predict 6D poses on unlabelled images, a video or a webcam: ``python predict.py ckpt_path=… input=…``
(conf/predict.yaml, docs/predict.md)."""
import hydra
from omegaconf import DictConfig

from singleshot6d.predict.cli import run_predict  # also registers the config resolvers


@hydra.main(version_base="1.3", config_path="conf", config_name="predict")
def main(cfg: DictConfig) -> dict:
    return run_predict(cfg)


if __name__ == "__main__":
    main()
