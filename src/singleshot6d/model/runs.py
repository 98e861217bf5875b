"""The run index behind ``ckpt_path=``: the runs under ``paths.log_dir`` and their checkpoints.

A run is a folder with a ``checkpoints/`` subfolder anywhere under ``paths.log_dir``: a training
run (``train/runs/<time>``), a debug run (``debug/runs/<time>``) or a job of a multirun
(``<task>/multiruns/<time>/<job>``). ``ckpt_path=`` takes ``last`` (the newest ``last.ckpt``),
``best`` (the newest ``best_epoch*.ckpt``, the checkpoint a run's test used), a run folder or a
file; :func:`resolve_checkpoint` turns it into a verified file and logs which run it picked.

For a resume (``train.py ckpt_path=last``) only runs of the same config are candidates: the same
``object``/``objects``, ``model`` and ``data`` (its ``loader`` settings aside) in the run's
``.hydra/config.yaml``; multirun jobs only when a multirun folder is named.
"""
from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import yaml

from singleshot6d.core.errors import ConfigError
from singleshot6d.model.checkpoint import check_checkpoint_file
from singleshot6d.model.files import read_torch_file

log = logging.getLogger(__name__)

#: The names ``ckpt_path=`` takes besides a run folder or a file.
CHECKPOINT_NAMES = ("best", "last")
#: The config sections a resumed run must share with the run it continues (``data.loader`` aside;
#: ``custom_objects``: the folder list behind ``objects=custom``, which its unresolved form does not show).
RUN_IDENTITY = ("object", "objects", "custom_objects", "model", "data")


@dataclass(frozen=True)
class Run:
    """A run folder (its ``checkpoints/`` inside) under ``log_dir``."""

    folder: Path
    log_dir: Path

    @property
    def multirun(self) -> bool:
        return "multiruns" in self.folder.relative_to(self.log_dir).parts

    def checkpoint(self, name: str) -> Path | None:
        """``checkpoints/last.ckpt`` (``last``) or the newest ``checkpoints/best_epoch*.ckpt`` (``best``)."""
        files = list((self.folder / "checkpoints").glob("last.ckpt" if name == "last" else "best_epoch*.ckpt"))
        return max(files, key=lambda p: p.stat().st_mtime) if files else None

    def identity(self) -> dict | None:
        """The :data:`RUN_IDENTITY` sections of the run's ``.hydra/config.yaml`` (unresolved), or None."""
        path = self.folder / ".hydra" / "config.yaml"
        if not path.is_file():
            return None
        return config_identity(yaml.safe_load(path.read_text()) or {})


def config_identity(config: Mapping[str, Any]) -> dict:
    """The :data:`RUN_IDENTITY` sections of a plain (unresolved) config, without ``data.loader``."""
    out = {key: config.get(key) for key in RUN_IDENTITY}
    if isinstance(out["data"], Mapping):
        out["data"] = {k: v for k, v in out["data"].items() if k != "loader"}
    return out


def _differences(ours: Any, theirs: Any, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two plain configs."""
    if isinstance(ours, Mapping) and isinstance(theirs, Mapping):
        return [d for k in sorted(set(ours) | set(theirs), key=str)
                for d in _differences(ours.get(k), theirs.get(k), f"{prefix}{k}.")]
    return [] if ours == theirs else [f"{prefix.rstrip('.')}={theirs}"]


def find_runs(log_dir: Path) -> list[Run]:
    """Every run under ``log_dir``, newest checkpoint first."""
    folders = {p.parent for p in Path(log_dir).glob("**/checkpoints") if p.is_dir()}
    newest = {f: max((c.stat().st_mtime for c in (f / "checkpoints").glob("*.ckpt")), default=0.0) for f in folders}
    return [Run(f, Path(log_dir)) for f in sorted(folders, key=lambda f: -newest[f])]


def resolve_checkpoint(ckpt_path: str | None, log_dir: Path, exclude: Path | None = None,
                       identity: Mapping[str, Any] | None = None, prefer: str = "best") -> str | None:
    """``ckpt_path=`` → a verified checkpoint file (:func:`check_checkpoint_file`), the pick logged.

    ``last`` / ``best``: that checkpoint of the newest run under ``log_dir`` (the run folder
    ``exclude`` left out). With ``identity`` (:func:`config_identity` of the
    config that resumes) only runs of that identity count and multirun jobs are left out; where none
    fits, a :class:`ConfigError` names the candidates and how they differ. A run folder: its ``prefer``
    checkpoint, else its other one. Anything else must be a file.
    """
    if not ckpt_path:
        return None
    name = str(ckpt_path)
    if name in CHECKPOINT_NAMES:
        path = _newest(name, Path(log_dir), exclude, identity)
    elif Path(name).is_dir():
        run = Run(Path(name), Path(name))
        path = run.checkpoint(prefer) or run.checkpoint("last" if prefer == "best" else "best")
        if path is None:
            raise FileNotFoundError(f"ckpt_path={name}: the folder has no checkpoints/last.ckpt or "
                                    "checkpoints/best_epoch*.ckpt (give a run folder or a .ckpt file)")
        log.info("ckpt_path=%s → %s", name, path)
    else:
        path = Path(name)
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint not found: {name} (ckpt_path= takes best, last, a run folder "
                                    "or a .ckpt file)")
    check_checkpoint_file(path)
    return str(path)


def _newest(name: str, log_dir: Path, exclude: Path | None, identity: Mapping[str, Any] | None) -> Path:
    skip = Path(exclude).resolve() if exclude is not None else None
    runs = [r for r in find_runs(log_dir) if r.folder.resolve() != skip and r.checkpoint(name)]
    if not runs:
        raise FileNotFoundError(f"ckpt_path={name}: no run with a checkpoints/{'last.ckpt' if name == 'last' else 'best_epoch*.ckpt'} "
                                f"under {log_dir} (train first, or give a run folder or a file: ckpt_path=<file.ckpt>)")
    if identity is not None:
        single = [r for r in runs if not r.multirun]
        stored = {r: r.identity() for r in single}
        differ = {r: _differences(dict(identity), stored[r]) for r in single if stored[r] is not None}
        fitting = [r for r in single if not differ.get(r)]
        if not fitting:
            named = "; ".join(f"{r.checkpoint(name)} ({', '.join(differ[r][:2]) if r in differ else 'a multirun job'})"
                              for r in (single or runs)[:3])
            raise ConfigError(f"ckpt_path={name}: no run under {log_dir} has this config (object, model, data); "
                              f"the newest: {named}; give one with ckpt_path=<run folder or file.ckpt>")
        runs = fitting
    run = runs[0]
    path = run.checkpoint(name)
    kind = "multirun job" if run.multirun else "run"
    log.info("ckpt_path=%s → %s (the newest %s of %d under %s: %s)", name, path, kind, len(runs), log_dir,
             run.folder.relative_to(log_dir))
    return path


def check_fits(path: str | Path, net_state: Mapping[str, torch.Tensor]) -> None:
    """ConfigError naming both shapes when checkpoint ``path``'s ``state_dict`` does not fit
    ``net_state`` (the state dict of the module that is to load it)."""
    state = read_torch_file(Path(path)).get("state_dict", {})
    wrong = [(k, tuple(v.shape), tuple(net_state[k].shape)) for k, v in state.items()
             if k in net_state and tuple(v.shape) != tuple(net_state[k].shape)]
    if wrong:
        key, theirs, ours = wrong[0]
        raise ConfigError(f"{path} does not fit the model: {key} is {theirs} in the checkpoint but {ours} in this "
                          f"config ({len(wrong)} tensors differ); resume it with the object/model settings of its run")
