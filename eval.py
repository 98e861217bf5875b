"""Evaluate a checkpoint or darknet weights: ``python eval.py ckpt_path=… [overrides]`` (conf/eval.yaml)."""
import hydra
from omegaconf import DictConfig

from singleshot6d.tasks.common import run_task
from singleshot6d.tasks.evaluate import evaluate  # also registers the config resolvers


@hydra.main(version_base="1.3", config_path="conf", config_name="eval")
def main(cfg: DictConfig) -> float | None:
    return run_task(evaluate, cfg)  # a failed data check: one line per problem, exit 1


if __name__ == "__main__":
    main()
