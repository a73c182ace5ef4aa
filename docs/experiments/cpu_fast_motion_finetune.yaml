# Fine-tuning of the step-3500 weights with the blob-shape loss and 2.5x faster motion (max_flow_px 0.5,
# the motion of the first pretraining epoch), 600 steps at 128x96 on the 2-core CPU: can the heat learn to
# follow the motion within a frame interval? (docs/MODEL_CARD.md, "Fine-tuning with the blob-shape loss").
# The starting file is in the repository's history:
#   mkdir -p runs && git show d9d691e:src/fedetr/weights/fedetr_default.pt > runs/step3500.pt
#   fedetr train --config docs/experiments/cpu_fast_motion_finetune.yaml --out runs/ft_fast
#   fedetr train --out runs/ft_fast --export-only --calibrate 0.375/0.45 --weights runs/ft_fast600.pt
seed: 3
init_weights: runs/step3500.pt
data:
  height: 96
  width: 128
  batch_size: 2
  steps: 1
  batches_per_epoch: 600
  frames_per_video: [200, 3000]
  raw_frames_base: 46
  raw_frames_base_epochs: 2
  raw_frames_cycle: [19, 46, 82]
  num_workers: 1
  max_flow_px: 0.5
pretrain:
  epochs: 1
  lr: 1.25e-4
  lr_gamma: 0.5
  shape_weight: 2.0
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
