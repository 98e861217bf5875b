"""Train a single-shot 6D pose model: ``python train.py [overrides]`` (conf/train.yaml, docs/training.md)."""
import hydra
from omegaconf import DictConfig

from singleshot6d.tasks.common import run_task
from singleshot6d.tasks.train import train  # also registers the config resolvers


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    return run_task(train, cfg)  # a failed data check: one line per problem, exit 1


if __name__ == "__main__":
    main()
