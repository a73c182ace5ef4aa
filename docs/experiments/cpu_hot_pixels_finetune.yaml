# Fine-tuning of the step-3500 weights with hot pixels in half of the videos (1e-4 to 2e-3 of the
# pixels, 50 Hz to 2 kHz each, both drawn log-uniformly), 400 steps at 128x96 on the 2-core CPU (see
# docs/MODEL_CARD.md, "Fine-tuning with hot pixels"). The starting file is in the repository's history:
#   mkdir -p runs && git show d9d691e:src/fedetr/weights/fedetr_default.pt > runs/step3500.pt
#   fedetr train --config docs/experiments/cpu_hot_pixels_finetune.yaml --out runs/ft_hot
#   fedetr train --out runs/ft_hot --export-only --calibrate 0.375/0.45 --weights runs/ft_hot400.pt
seed: 2
init_weights: runs/step3500.pt
data:
  height: 96
  width: 128
  batch_size: 2
  steps: 1
  batches_per_epoch: 400
  frames_per_video: [200, 3000]
  raw_frames_base: 46
  raw_frames_base_epochs: 2
  raw_frames_cycle: [19, 46, 82]
  num_workers: 1
  max_flow_px: 0.2
  hot_pixel_probability: 0.5
  hot_pixel_fraction: [1.0e-4, 2.0e-3]
  hot_pixel_hz: [50.0, 2000.0]
pretrain:
  epochs: 1
  lr: 1.25e-4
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
