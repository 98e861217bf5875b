# The paper's resolution table: one model evaluated at several input sizes, accuracy and frames per
# second (network + decoding + PnP, batch 1) in one table:
#   python eval.py -m -cd sweeps -cn resolution ckpt_path=<file.ckpt | best | last>
# (the data of the checkpoint's run, docs/training.md "Evaluation"; data.test_size=… picks other sizes)
# → logs/eval/multiruns/<time>/resolution.md and resolution.csv (one row per size: a link to the
# job's folder, data.test_size, the metrics; test/fps after evaluation.fps_warmup_images).
defaults:
  - eval
  - _self_

data:
  loader:
    batch_size: 1
hydra:
  sweeper:
    params:
      data.test_size: 416,480,544,608,672  # the paper lists 688, no multiple of 32; 672 = the released code's size
  callbacks:
    gather:
      _target_: singleshot6d.tasks.sweeps.GatherMetrics
      columns: [test/proj5, test/add10, test/5cm5deg, test/iou50, test/proj_auc, test/proj_err_median_px,
                test/add_err_median_mm, test/fps]
      name: resolution
