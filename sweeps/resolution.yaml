# The paper's resolution table: one model evaluated at several input sizes, accuracy and frames per
# second (network + decoding + PnP, batch 1) in one table:
#   python eval.py -m -cd sweeps -cn resolution ckpt_path=<file.ckpt> [data overrides of its training]
# → logs/eval/multiruns/<time>/summary.md and summary.csv (one row per size).
defaults:
  - eval
  - _self_

data:
  batch_size: 1
hydra:
  sweeper:
    params:
      data.test_size: 416,480,544,608,672  # the paper lists 688, no multiple of 32; 672 = the released code's size
  callbacks:
    gather:
      _target_: sweeps.gather.GatherMetrics
      columns: [test/proj5, test/add10, test/5cm5deg, test/iou50, test/fps]
      name: resolution
