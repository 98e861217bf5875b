"""Inference on unlabelled images, videos and webcams (``python predict.py``).

:mod:`.settings` (the predict config as typed settings), :mod:`.sources` (images, videos, webcams),
:mod:`.models` (where the model comes from), :mod:`.backends` (what runs it), :mod:`.auto`
(``backend=auto`` and the backends by name), :mod:`.int8` (int8 calibrated on a checkpoint's training
images, the model cache), :mod:`.export` (ONNX export and runner), :mod:`.quantize` (int8 quantization),
:mod:`.predictor` (:class:`Predictor`), :mod:`.writers` (JSON, overlays, BOP CSV, window), :mod:`.cli`
(the task). Camera files: :mod:`singleshot6d.core.camera`; checkpoints: :mod:`singleshot6d.model.checkpoint`.
The names below are the package's public API.
"""
from singleshot6d.core.camera import (Camera, CameraFileError, camera_from_config, camera_from_dict,
                                 camera_size_warning, default_camera, load_camera)
from singleshot6d.model.checkpoint import Checkpoint, ModelSpec, ObjectInfo
from singleshot6d.predict.auto import BACKENDS, backend_name, build_backend, choose_backend
from singleshot6d.predict.backends import TorchBackend, make_backend
from singleshot6d.predict.models import (export_model, load_darknet_model, load_model, objects_from_config, onnx_spec,
                                         spec_sidecar)
from singleshot6d.predict.cli import run_prediction, run_predict
from singleshot6d.data.batch import preprocess
from singleshot6d.model.yolo import check_input_size
from singleshot6d.predict.predictor import Predictor
from singleshot6d.predict.settings import ModelSource, PredictSettings, from_config
from singleshot6d.predict.sources import (Frame, ImageSource, UnreadableImageError, VideoSource, open_source,
                                          read_image)
from singleshot6d.predict.writers import Display, ResultWriter, detection_record, draw_detections, gui_unavailable_reason

__all__ = [
    "Camera", "CameraFileError", "camera_from_config", "camera_from_dict", "camera_size_warning", "default_camera",
    "load_camera", "Checkpoint", "ModelSpec", "ObjectInfo", "TorchBackend", "export_model",
    "load_darknet_model", "load_model", "make_backend", "objects_from_config", "onnx_spec", "spec_sidecar",
    "run_predict", "run_prediction", "ModelSource", "PredictSettings", "from_config", "Predictor", "check_input_size", "preprocess", "Frame", "ImageSource", "UnreadableImageError",
    "VideoSource", "open_source", "read_image", "Display", "ResultWriter", "detection_record", "draw_detections",
    "gui_unavailable_reason", "BACKENDS", "backend_name", "build_backend", "choose_backend",
]
