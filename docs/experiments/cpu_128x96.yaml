# EXPERIMENT, not the shipped weights (see docs/MODEL_CARD.md, "A longer CPU run"): 1750 steps at 128x96
# with the release's motion per sub-frame, run 19:25-20:46 UTC (81 min wall) on 2026-12-14 beside other jobs
# (resumed once at step 150). Its weights scored worse than the shipped ones on the mini benchmark.
#   fedetr train --config docs/experiments/cpu_128x96.yaml --out runs/cpu_128x96
seed: 0
data:
  height: 96
  width: 128
  batch_size: 1
  steps: 2
  batches_per_epoch: 350
  frames_per_video: [200, 6000]
  raw_frames_base: 46
  raw_frames_base_epochs: 2
  raw_frames_cycle: [19, 46, 82]
  num_workers: 1
  max_flow_px: 0.25
stage_a:
  epochs: 4
  lr: 5.0e-4
  alpha: 0.25
  milestones: [1, 2, 3]
  lr_gamma: 0.75
  alpha_gamma: 2.0
stage_b:
  epochs: 1
  lr: 5.0e-4
  alpha: 2.0
trainer:
  accelerator: cpu
  devices: 1
  precision: 32-true
  checkpoint_every_n_steps: 50
  log_every_n_steps: 5
  threads: 1
  progress_bar: false
