"""Starting weights of a :class:`~singleshot6d.model.yolo.YoloPose` (``model.init_weights``).

Three kinds of source:

* a darknet ``.weights`` file (a full model or a trunk such as ``darknet19_448.conv.23``):
  :func:`~singleshot6d.model.darknet.load_darknet_weights`;
* a PyTorch file: a Lightning checkpoint of this project (``.ckpt``; the ``net.`` tensors of its
  ``state_dict``), a plain state dict, or a trunk file written by :func:`save_trunk`. Every tensor
  whose name and shape match is copied; the head is copied only when it has the same shape (same
  classes and anchors), so a model of one object starts a model of another;
* ``pretrained``: the pose-pretrained trunk of the model's width shipped in the package
  (:data:`PACKAGED_DIR`, made by ``python -m singleshot6d.model.pretrained CKPT``).
"""
from __future__ import annotations

import argparse
import logging
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch

from .files import read_torch_file
from .yolo import YoloPose

log = logging.getLogger(__name__)

#: ``model.init_weights`` value naming the packaged pose-pretrained trunk.
PRETRAINED = "pretrained"
#: Folder of the packaged trunks, one file per network width (:func:`packaged_trunk`).
PACKAGED_DIR = Path(__file__).resolve().parent / "weights"
#: Suffixes read as PyTorch files (any other file is read as a PyTorch zip archive if it is one, else
#: as darknet weights: darknet trunks are named like ``darknet19_448.conv.23``).
TORCH_SUFFIXES = (".ckpt", ".pt", ".pth")
#: Parameter-name prefixes of the trunk: everything but the head.
TRUNK_PREFIXES = ("stage1.", "stage2.", "passthrough.", "fuse.")


@dataclass(frozen=True)
class TorchLoadReport:
    """What :func:`load_torch_weights` copied: ``copied`` tensor names, ``kept`` (the model's own
    initialisation: absent from the file or of another shape) and the ``source`` file."""

    source: str
    copied: tuple[str, ...]
    kept: tuple[str, ...]


def packaged_trunk(width: float) -> Path:
    """The packaged trunk file for a network ``width``; FileNotFoundError (naming the folder, the
    widths it has and how to make one) when there is none."""
    path = PACKAGED_DIR / f"trunk_w{width:g}.pt"
    if not path.is_file():
        have = sorted(p.stem for p in PACKAGED_DIR.glob("trunk_w*.pt"))
        raise FileNotFoundError(
            f"model.init_weights={PRETRAINED}: no pose-pretrained trunk for width {width:g} in {PACKAGED_DIR} "
            f"(it has: {', '.join(have) or 'none'}). Train one (docs/training.md, \"A pose-pretrained trunk\") "
            f"and write it there with `python -m singleshot6d.model.pretrained CKPT`, or give "
            f"model.init_weights=<file.ckpt|file.pt|file.weights>, or model.init_weights=null to train from scratch")
    return path


def _state_dict(path: Path) -> Mapping[str, torch.Tensor]:
    """The network tensors of a PyTorch file (Lightning checkpoint, ``{"state_dict": …}`` or a plain
    state dict), names without the LightningModule's ``net.`` prefix."""
    try:
        blob = read_torch_file(path)
    except ValueError as error:
        raise ValueError(f"{path}: not a PyTorch checkpoint or state dict ({error})") from error
    if isinstance(blob, Mapping) and isinstance(blob.get("state_dict"), Mapping):
        blob = blob["state_dict"]
    if not isinstance(blob, Mapping) or not all(isinstance(v, torch.Tensor) for v in blob.values()):
        raise ValueError(f"{path}: holds no state dict of tensors (a Lightning .ckpt, a state dict or a trunk file)")
    if any(k.startswith("net.") for k in blob):
        blob = {k[len("net."):]: v for k, v in blob.items() if k.startswith("net.")}
    return blob


def load_torch_weights(model: YoloPose, path: str | Path) -> TorchLoadReport:
    """Copy the tensors of a PyTorch file into ``model`` (in place) where name and shape match.

    Raises ValueError naming the file when its trunk does not fit (another width, or not this network).
    Logs how many tensors were copied and which were kept at their initialisation (e.g. the head of a
    model with other classes)."""
    path = Path(path)
    source = _state_dict(path)
    own = model.state_dict()
    copied = [k for k, v in source.items() if k in own and own[k].shape == v.shape]
    misfit = [k for k, v in source.items() if k.startswith(TRUNK_PREFIXES) and k in own and own[k].shape != v.shape]
    if misfit or not any(k.startswith(TRUNK_PREFIXES) for k in copied):
        first = next((f"{k} {tuple(v.shape)}" for k, v in source.items() if k.endswith("conv.weight")), "none")
        raise ValueError(
            f"{path}: its trunk does not fit this network (width {model.width:g}: stage1.0.conv.weight "
            f"{tuple(own['stage1.0.conv.weight'].shape)}; the file's first conv: {first}); give weights of "
            f"a network of the same width (model.width)")
    with torch.no_grad():
        for k in copied:
            own[k].copy_(source[k].to(own[k].dtype))
    kept = tuple(k for k in own if k not in set(copied))
    report = TorchLoadReport(str(path), tuple(copied), kept)
    log.info("init_weights: %d of %d tensors from %s%s", len(copied), len(own), path,
             f"; kept at initialisation: {', '.join(sorted({k.split('.')[0] for k in kept}))}" if kept else "")
    return report


def load_init_weights(model: YoloPose, init_weights: str | Path) -> None:
    """Load ``model.init_weights`` into ``model``: ``pretrained``, a PyTorch file (a ``.ckpt``/``.pt``/
    ``.pth`` name or a zip archive as ``torch.save`` writes) or else a darknet file (see the module doc).
    FileNotFoundError names a missing file."""
    path = packaged_trunk(model.width) if str(init_weights) == PRETRAINED else Path(init_weights)
    if not path.is_file():
        raise FileNotFoundError(f"model.init_weights: no such file {path}")
    if path.suffix in TORCH_SUFFIXES or zipfile.is_zipfile(path):  # torch.save writes a zip archive
        load_torch_weights(model, path)
    else:  # darknet, whatever the name (darknet19_448.conv.23)
        from .darknet import load_darknet_weights

        load_darknet_weights(model, path)


def save_trunk(source: str | Path, out: str | Path) -> dict[str, int]:
    """Write the trunk tensors (all but the head) of a checkpoint or state dict ``source`` to ``out``
    as float16 (half the size; they are copied back in the model's dtype). Returns ``{"tensors": n,
    "bytes": file size}``."""
    trunk = {k: (v.half() if v.is_floating_point() else v) for k, v in _state_dict(Path(source)).items()
             if k.startswith(TRUNK_PREFIXES)}
    if not trunk:
        raise ValueError(f"{source}: holds no trunk tensors ({', '.join(TRUNK_PREFIXES)})")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(trunk, out)
    return {"tensors": len(trunk), "bytes": out.stat().st_size}


def main(argv: list[str] | None = None) -> int:
    """``python -m singleshot6d.model.pretrained CKPT [--out FILE]``: a checkpoint's trunk as the
    packaged ``pretrained`` trunk of its width (or to ``--out``)."""
    parser = argparse.ArgumentParser(prog="python -m singleshot6d.model.pretrained", description=main.__doc__)
    parser.add_argument("ckpt", help="a checkpoint (.ckpt) or state dict of the network")
    parser.add_argument("--width", type=float, default=None,
                        help="the network width (default: read from the checkpoint's model config)")
    parser.add_argument("--out", default=None, help=f"output file (default: {PACKAGED_DIR}/trunk_w<width>.pt)")
    args = parser.parse_args(argv)
    width = args.width
    if args.out is None and width is None:
        blob = read_torch_file(args.ckpt)
        width = ((blob.get("hyper_parameters") or {}).get("net") or {}).get("width")
        if width is None:
            parser.error(f"{args.ckpt} does not say its width; give --width or --out")
    out = Path(args.out) if args.out else PACKAGED_DIR / f"trunk_w{float(width):g}.pt"
    if out.exists():
        parser.error(f"{out} exists; remove it first (nothing is overwritten)")
    written = save_trunk(args.ckpt, out)
    print(f"wrote {out}: {written['tensors']} trunk tensors, {written['bytes'] / 1e6:.1f} MB (float16)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
