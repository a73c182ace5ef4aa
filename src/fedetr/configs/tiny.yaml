# Smoke/CI size: 32x48 images, 2 windows per batch, a few batches. Checks the machinery, learns nothing.
seed: 0
data:
  height: 32
  width: 48
  batch_size: 1
  steps: 2
  batches_per_epoch: 3
  frames_per_video: [20, 60]
  raw_frames_base: 10
  raw_frames_base_epochs: 1
  raw_frames_cycle: [10, 19]
  num_workers: 0
stage_a:
  epochs: 1
  milestones: []
stage_b:
  epochs: 1
trainer:
  accelerator: cpu
  checkpoint_every_n_steps: 2
  log_every_n_steps: 1
  threads: 1
  progress_bar: false
