"""Evaluate a checkpoint or darknet weights: ``python eval.py ckpt_path=… [overrides]`` (conf/eval.yaml)."""
import hydra
from omegaconf import DictConfig

from singleshot6d.tasks.common import optimized_value
from singleshot6d.tasks.evaluate import evaluate  # also registers the config resolvers


@hydra.main(version_base="1.3", config_path="conf", config_name="eval")
def main(cfg: DictConfig) -> float | None:
    return optimized_value(evaluate(cfg), cfg.get("optimized_metric"))


if __name__ == "__main__":
    main()
