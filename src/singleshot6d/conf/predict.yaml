# python predict.py ckpt_path=<file.ckpt> input=<dir | image | video | webcam:N> [key=value ...]
# python predict.py weights=<file.weights> object=cat object.mesh=<cat.ply> model=paper input=…
# python predict.py onnx=<model.onnx> input=…              (model.json beside it, or object=…)
# python predict.py ckpt_path=… export=onnx                (writes model.onnx + model.json, exits)
# python predict.py ckpt_path=… export=onnx_int8           (int8 calibrated on the run's training images)
# python predict.py ckpt_path=… export=torch_int8          (PyTorch's int8, the same images; needs .[torchao])
# Outputs go to a new run directory (conf/hydra/default.yaml); see docs/predict.md.
defaults:
  - _self_
  - object: builtin_duck  # weights= / onnx= without model.json: the object the model predicts
  - objects: single  # the model's classes (linemod13 for the 13-class Occlusion model)
  - model: paper  # weights= only: the architecture (width, num_anchors, …); a checkpoint stores its own
  - decode: paper  # paper (3×3 averaging) | reference (the released code's decoding)
  - paths: default
  - hydra: default

task_name: predict
ckpt_path: null  # a PoseModule .ckpt, or a run folder, `best` or `last` (the newest run's, see train_task_name)
weights: null  # a darknet .weights file (full model)
onnx: null  # an .onnx file written by export=onnx (or python -m singleshot6d.predict.export)
train_task_name: null  # ckpt_path=best|last: the newest run under paths.log_dir (train, debug, multirun jobs); a name: under paths.log_dir/<name>/ only
input: null  # a folder of images (sorted), one image, a video file, or webcam:N
camera: null  # null: LINEMOD_K (640×480); or a JSON file: {fx, fy, cx, cy} or {K: 3×3} (+ width, height)
# null: the checkpoint's data.input_size (its training run's input side; data.test_size is not read), else 416
input_size: null  # square network input (multiple of 32)
batch_size: 1
backend: auto  # auto | eager | fast | onnx | onnx_int8 | torch_int8 (docs/model.md, "Backends"); auto logs its choice
fast: null  # deprecated: fast=true is backend=fast, fast=false is backend=eager
fast_dtype: auto  # auto | float32 | bfloat16 | float16
device: cpu  # cpu | cuda (PyTorch backends)
threads: null  # CPU threads of torch and onnxruntime (null: their defaults; 1 is fastest on a busy machine)
export: null  # onnx: write <run dir>/model.onnx and model.json; onnx_int8: model_int8.onnx, torch_int8: model_torch_int8.pt2 (+ .json); then exit
cache_dir: ${paths.log_dir}/cache  # ONNX / int8 models per checkpoint (backend=auto uses a cached int8 model); null: none
int8:  # export=/backend= onnx_int8 (onnxruntime static QDQ) and torch_int8 (PT2E; the first three keys only) (singleshot6d.predict.quantize)
  calibration_images: 64  # training images of the checkpoint's dataset, evenly spaced over the split
  split: null  # null: the checkpoint's training split
  data_root: null  # null: the dataset folder stored in the checkpoint
  per_channel: true  # one int8 weight scale per output channel
  exclude_head: false  # true: the final 1×1 head conv stays float32 (measured: no accuracy gain, docs/model.md)
  method: percentile  # percentile | minmax | entropy (activation ranges; percentile: within 1 point of float32, docs/model.md)
show: false  # open a window with the overlays (needs opencv-python with GUI and a display)
overlays: true  # write overlay PNGs (images) or an mp4 (video / webcam)
skip_unreadable: false  # true: unreadable images are logged and listed in summary.json, not an error
max_frames: null  # stop after this many images / frames (useful for webcam:N)
meshes_from: null  # weights=/onnx=: a LINEMOD folder (<name>/<name>.ply) or BOP dataset (models/) holding the meshes
mesh_scale: 1.0  # weights=/onnx=: multiplies object.mesh coordinates to metres (BOP meshes in mm: 0.001)
