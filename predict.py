"""Predict 6D poses on unlabelled images, a video or a webcam: ``python predict.py ckpt_path=… input=…``
(conf/predict.yaml, docs/predict.md). The same as ``singleshot6d predict`` (singleshot6d.cli).
"""
from singleshot6d.cli import predict_main

if __name__ == "__main__":
    predict_main()
