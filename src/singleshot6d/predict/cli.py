"""The task behind ``python predict.py``: model → source → predictor → writer (conf/predict.yaml)."""
from __future__ import annotations

import logging
import time
from typing import Iterator

import torch
from tqdm import tqdm

import singleshot6d.core.resolvers  # noqa: F401 - registers the config resolvers the object configs use
from singleshot6d.core.camera import camera_from_config, camera_size_warning
from singleshot6d.core.errors import ConfigError, as_input_error
from singleshot6d.predict.auto import build_backend
from singleshot6d.predict.models import export_model, load_model
from singleshot6d.predict.int8 import export_int8
from singleshot6d.model.yolo import resolve_input_size
from singleshot6d.predict.predictor import Predictor
from singleshot6d.predict.settings import PredictSettings, from_config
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
    """``python predict.py``: :func:`run_prediction` with the settings of the composed config ``cfg``."""
    return run_prediction(from_config(cfg))


def run_prediction(settings: PredictSettings) -> dict:
    """Predict poses on ``settings.input`` and write the outputs into ``settings.output_dir`` (see
    :class:`ResultWriter`), or with ``export=…`` write the exported model there and stop.

    Returns the run summary (``frames``, ``detections``, ``pnp_failed``, ``skipped_unreadable``,
    ``outputs`` …; for an export ``{"onnx": path}``, ``{"torch_int8": path}`` for export=torch_int8).
    """
    s = settings
    s.output_dir.mkdir(parents=True, exist_ok=True)
    if s.threads:
        torch.set_num_threads(int(s.threads))
    source = camera = None
    if not s.export:  # the inputs first: a wrong path is named before a model loads
        try:
            if s.input is None:
                raise ValueError("predict.py needs input=<directory | image | video | webcam:N>")
            camera = None if s.camera is None else camera_from_config(s.camera)
            source = open_source(s.input, skip_unreadable=s.skip_unreadable, max_frames=s.max_frames)
        except (ValueError, FileNotFoundError) as error:
            raise as_input_error(error)
    try:
        net, spec, runner, model_file = load_model(s.model, s.threads)
    except BaseException:
        if source is not None:
            source.close()
        raise
    input_size = resolve_input_size(s.input_size, spec.test_size, spec.input_size)
    if not s.export and camera is None:  # the training run's camera, else LINEMOD's
        camera = spec.camera or camera_from_config(None)
        log.info("camera: %s (camera= gives another)", camera.source)
    if s.export:
        return _export(s, net, spec, model_file, input_size)
    if runner is not None:
        if s.backend in ("eager", "fast"):
            log.info("backend=%s has no effect with onnx=: onnxruntime runs the file", s.backend)
        backend = runner
    else:
        backend = build_backend(s.backend, net, spec, input_size, model_file, s.cache_dir, device=s.device,
                                fast_dtype=s.fast_dtype, threads=s.threads, int8=s.int8)
    predictor = Predictor(backend, spec, camera.K, input_size, s.decode)
    display = None
    if s.show:
        reason = gui_unavailable_reason()
        if reason is None:
            display = Display()
        else:
            log.warning("show=true: cannot open a window: %s", reason)
    writer = ResultWriter(s.output_dir, spec, camera, video_fps=source.fps,
                          video_stem=source.stem if source.is_video else None, overlays=s.overlays)
    total = source.total if source.is_video else len(source)
    if source.is_video and total is None:
        log.info("reading %s until Ctrl-C%s", source.description, " or q in the window" if display else "")
    log.info("predicting %s with %s at %d px into %s", source.description,
             type(backend).__name__, input_size, s.output_dir)
    warned: set = set()
    progress = tqdm(total=total, desc="predict", unit="img")
    finished = False
    try:
        for batch in _batches(iter(source), s.batch_size):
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
             summary["pnp_failed"], s.output_dir)
    return summary


def _export(s: PredictSettings, net, spec, model_file: str | None, input_size: int) -> dict:
    """``export=onnx | onnx_int8 | torch_int8``: the model file written into the run directory."""
    if s.export not in ("onnx", "onnx_int8", "torch_int8"):
        raise ConfigError(f"export={s.export!r}: the export formats are onnx, onnx_int8 and torch_int8")
    if net is None:
        raise ConfigError(f"export={s.export} needs a PyTorch model (ckpt_path= or weights=), not onnx=")
    if s.export == "onnx":
        return {"onnx": str(export_model(net, spec, s.output_dir, input_size))}
    if not s.model.ckpt_path:
        raise ConfigError(f"export={s.export} needs ckpt_path= (int8 is calibrated on the checkpoint's "
                         "training images)")
    made = export_int8(net, spec, model_file, s.cache_dir, s.output_dir, input_size, s.int8, s.export)
    return {"onnx" if s.export == "onnx_int8" else "torch_int8": str(made)}
