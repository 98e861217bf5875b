"""Train a single-shot 6D pose model: ``python train.py [overrides]`` (conf/train.yaml, docs/training.md).

The same as ``singleshot6d train`` (singleshot6d.cli; the configs live in src/singleshot6d/conf).
"""
from singleshot6d.cli import train_main

if __name__ == "__main__":
    train_main()
