# The recipe of our shipped weights (src/fedetr/weights/fedetr_default.pt, docs/MODEL_CARD.md) on a 2-core CPU:
# fedetr's supervised corner pretraining only (pretrain section; the paper's self-supervised stages, which
# did not learn usable heatmaps within a CPU budget, are left out), 128x96 images, 2 streams, truncated
# BPTT over 1 window (10 heatmaps), 4 epochs of 1000 steps (about 1.4 s per step with one simulator
# worker: 95 min), lr 1e-3 halved per epoch. Export with --calibrate (see the model card):
#   fedetr train --config cpu --out runs/cpu
#   fedetr train --out runs/cpu --export-only --calibrate 0.35/0.42 --weights fedetr_default.pt
seed: 0
data:
  height: 96
  width: 128
  batch_size: 2
  steps: 1
  batches_per_epoch: 1000
  frames_per_video: [200, 3000]
  raw_frames_base: 46
  raw_frames_base_epochs: 2
  raw_frames_cycle: [19, 46, 82]
  num_workers: 1
  max_flow_px: 0.2
pretrain:
  epochs: 4
  lr: 1.0e-3
  lr_gamma: 0.5
stage_a:
  epochs: 0
stage_b:
  epochs: 0
trainer:
  accelerator: cpu
  devices: 1
  precision: 32-true
  checkpoint_every_n_steps: 100
  log_every_n_steps: 10
  threads: 2
  progress_bar: false
