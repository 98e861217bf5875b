"""The task behind ``python predict.py``: model → source → predictor → writer (conf/predict.yaml)."""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Iterator

import torch
from omegaconf import OmegaConf
from tqdm import tqdm

import singleshot6d.config  # noqa: F401 - registers the config resolvers the object configs use
from singleshot6d.camera import camera_from_config, camera_size_warning
from singleshot6d.errors import as_input_error
from singleshot6d.predict.auto import backend_name, build_backend
from singleshot6d.predict.backends import DEFAULT_INPUT_SIZE, export_model, load_model, model_source
from singleshot6d.predict.int8 import export_int8
from singleshot6d.predict.predictor import Predictor, check_input_size
from singleshot6d.predict.sources import Frame, open_source
from singleshot6d.predict.writers import Display, ResultWriter, gui_unavailable_reason

log = logging.getLogger(__name__)


def _batches(frames: Iterator[Frame], size: int) -> Iterator[list[Frame]]:
    batch: list[Frame] = []
    for frame in frames:
        batch.append(frame)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def run_predict(cfg) -> dict:
    """Predict poses on ``cfg.input`` and write the outputs into ``cfg.paths.output_dir`` (see
    :class:`ResultWriter`), or with ``export=onnx`` write the ONNX model there and stop.

    Returns the run summary (``frames``, ``detections``, ``pnp_failed``, ``skipped_unreadable``,
    ``outputs`` …; for an export ``{"onnx": path}``, ``{"torch_int8": path}`` for export=torch_int8).
    """
    out_dir = Path(cfg.paths.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    source = camera = None
    if not cfg.get("export"):  # the inputs first: a wrong path is named before a model loads
        try:
            if cfg.get("input") is None:
                raise ValueError("predict.py needs input=<directory | image | video | webcam:N>")
            camera = camera_from_config(cfg.get("camera"))
            source = open_source(cfg.input, skip_unreadable=bool(cfg.get("skip_unreadable")),
                                 max_frames=cfg.get("max_frames"))
        except (ValueError, FileNotFoundError) as error:
            raise as_input_error(error)
    try:
        net, spec, runner = load_model(cfg)
    except BaseException:
        if source is not None:
            source.close()
        raise
    input_size = int(cfg.get("input_size") or spec.input_size or DEFAULT_INPUT_SIZE)
    check_input_size(input_size)
    name = backend_name(cfg)
    int8 = OmegaConf.to_container(cfg.int8, resolve=True) if cfg.get("int8") else None
    model_file = model_source(cfg) if cfg.get("ckpt_path") else None
    if cfg.get("export"):
        if cfg.export not in ("onnx", "onnx_int8", "torch_int8"):
            raise ValueError(f"export={cfg.export!r}: the export formats are onnx, onnx_int8 and torch_int8")
        if net is None:
            raise ValueError(f"export={cfg.export} needs a PyTorch model (ckpt_path= or weights=), not onnx=")
        if cfg.export == "onnx":
            return {"onnx": str(export_model(net, spec, out_dir, input_size))}
        if not model_file:
            raise ValueError(f"export={cfg.export} needs ckpt_path= (int8 is calibrated on the checkpoint's "
                             "training images)")
        made = export_int8(net, spec, model_file, cfg.cache_dir, out_dir, input_size, int8, cfg.export)
        return {"onnx" if cfg.export == "onnx_int8" else "torch_int8": str(made)}
    if runner is not None:
        if name in ("eager", "fast"):
            log.info("backend=%s has no effect with onnx=: onnxruntime runs the file", name)
        backend = runner
    else:
        backend = build_backend(name, net, spec, input_size, model_source(cfg),
                                cfg.get("cache_dir"), device=str(cfg.get("device", "cpu")),
                                fast_dtype=str(cfg.get("fast_dtype", "auto")), threads=cfg.get("threads"),
                                int8=int8)
    decode_options = OmegaConf.to_container(cfg.decode, resolve=True) if cfg.get("decode") else {}
    predictor = Predictor(backend, spec, camera.K, input_size, decode_options)
    display = None
    if cfg.get("show"):
        reason = gui_unavailable_reason()
        if reason is None:
            display = Display()
        else:
            log.warning("show=true: cannot open a window: %s", reason)
    writer = ResultWriter(out_dir, spec, camera, video_fps=source.fps,
                          video_stem=source.stem if source.is_video else None,
                          overlays=bool(cfg.get("overlays", True)))
    total = source.total if source.is_video else len(source)
    if source.is_video and total is None:
        log.info("reading %s until Ctrl-C%s", source.description, " or q in the window" if display else "")
    log.info("predicting %s with %s at %d px into %s", source.description,
             type(backend).__name__, input_size, out_dir)
    warned: set = set()
    progress = tqdm(total=total, desc="predict", unit="img")
    finished = False
    try:
        for batch in _batches(iter(source), max(int(cfg.get("batch_size") or 1), 1)):
            for frame in batch:
                camera.check_image(frame.size, frame.path)
                message = camera_size_warning(camera, frame.size)
                if message and frame.size not in warned:
                    warned.add(frame.size)
                    log.warning(message)
            start = time.perf_counter()
            detections = predictor([f.image for f in batch])
            seconds = (time.perf_counter() - start) / len(batch)
            stop = False
            for frame, dets in zip(batch, detections):
                _, overlay = writer.write(frame, dets, seconds)
                if display is not None and overlay is not None and not display.show(overlay):
                    stop = True
            progress.update(len(batch))
            if stop:
                log.info("stopped from the window")
                break
        finished = True
    except KeyboardInterrupt:
        log.warning("interrupted: writing the results of the %d frames predicted so far", writer.num_frames)
        finished = True
    finally:
        progress.close()
        source.close()
        if display is not None:
            display.close()
        if not finished:  # an error: release the video file, leave the partial outputs for inspection
            writer.close_video()
    summary = writer.close(source.skipped)
    if source.skipped:
        log.warning("%d unreadable image(s) skipped (skip_unreadable=true): %s", len(source.skipped),
                    ", ".join(source.skipped))
    log.info("%d frames, %d detections (%d PnP failures) → %s", summary["frames"], summary["detections"],
             summary["pnp_failed"], out_dir)
    return summary
