"""Evaluate a checkpoint or darknet weights: ``python eval.py ckpt_path=best|last|<file> [overrides]``
(conf/eval.yaml). The same as ``singleshot6d eval`` (singleshot6d.cli).
"""
from singleshot6d.cli import eval_main

if __name__ == "__main__":
    eval_main()
