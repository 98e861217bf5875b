"""Reading PyTorch files (checkpoints, state dicts, trunks): the one policy, shared by
:class:`singleshot6d.model.checkpoint.Checkpoint` and ``model.init_weights``."""
from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch

from singleshot6d.core.errors import InputError


def read_torch_file(path: str | Path, what: str = "checkpoint") -> Any:
    """The contents of a ``torch.save`` file on the CPU: tensors and plain data (``weights_only``), or,
    for a Lightning checkpoint that pickles config objects in its hyper-parameters, everything.
    FileNotFoundError / :class:`~singleshot6d.core.errors.InputError` name the file and ``what`` it
    should have been."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        try:
            return torch.load(path, map_location="cpu", weights_only=True)
        except pickle.UnpicklingError:
            return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001 - torch raises several types for a file that is not its own
        raise InputError(f"cannot read {what} {path}: {type(err).__name__}: {err}") from err
