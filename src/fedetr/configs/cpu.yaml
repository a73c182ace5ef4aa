# The reduced schedule our shipped weights (src/fedetr/weights/fedetr_default.pt) were trained with,
# on a shared 2-core CPU (see docs/MODEL_CARD.md): 128x96 images, 1 stream, truncated BPTT over 2
# windows, 5 epochs of 350 batches; one torch thread plus one simulator worker process.
# Stage (a) keeps the release's shape (alpha x2 and lr x0.75 per milestone) compressed into 4 epochs;
# stage (b) is the release's one masked epoch. Motion per sub-frame is the release's (0.4 px at
# 240 px wide), scaled to 128 px.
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
