"""Thread settings for small CPU tensor work."""
from __future__ import annotations

from contextlib import contextmanager

import torch


@contextmanager
def one_thread(device: torch.device):
    """Run small CPU tensor work (decoding, loss targets) on one intra-op thread; no-op elsewhere.

    For ops of 10k–200k elements a parallel region costs more than it saves, and when other processes
    keep the cores busy each region can wait for a thread (docs/loss.md has the measurement).
    Restores the setting."""
    if device.type != "cpu" or torch.get_num_threads() == 1:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
