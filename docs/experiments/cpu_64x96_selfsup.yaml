# EXPERIMENT (the shipped weights until 2026-12-15, see docs/MODEL_CARD.md "Earlier weights"): the paper's
# self-supervised losses only, on a CPU budget. The reduced schedule those weights were trained with,
# on a shared 2-core CPU: 64x96 images, 1 stream, truncated BPTT over 2 windows, 4 epochs of 60 batches
# (one torch thread: two ran 6-18x slower here, see docs/MODEL_CARD.md).
# Stage (a) keeps the release's shape (alpha x2 and lr x0.75 per milestone) compressed into 3 epochs;
# stage (b) is the release's one masked epoch. See docs/MODEL_CARD.md.
seed: 0
data:
  height: 64
  width: 96
  batch_size: 1
  steps: 2
  batches_per_epoch: 60
  frames_per_video: [200, 6000]
  raw_frames_base: 46
  raw_frames_base_epochs: 2
  raw_frames_cycle: [19, 46, 82]
  num_workers: 0
stage_a:
  epochs: 3
  lr: 5.0e-4
  alpha: 0.25
  milestones: [1, 2]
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
  checkpoint_every_n_steps: 20
  log_every_n_steps: 1
  threads: 1
  progress_bar: false
