# EXPERIMENT, not shipped (docs/MODEL_CARD.md, "Fine-tuning the motion path"): the shipped weights' motion
# path only (trainable: the motion extractor, the offset predictors and the deformable steps; everything
# else frozen) with the frame-instant warp loss (pretrain.warp_weight, fedetr.train.losses.frame_instant_warp_loss)
# beside the focal loss, 128x96 on the 2-core CPU. The model card's four rows are this file with
# pretrain.warp_teacher: self / initial / initial-peak and warp_calibrate: null or [0.375, 0.45], stopped
# at 400 or 600 steps (--max-steps); its last row adds head.se and head.output to trainable:
#   fedetr train --config docs/experiments/cpu_warp_finetune.yaml --out runs/ft_warp --max-steps 400
#   fedetr train --out runs/ft_warp --export-only --calibrate 0.375/0.45 --weights runs/ft_warp400.pt
seed: 6
init_weights: src/fedetr/weights/fedetr_default.pt
trainable: [head.motion, head.offsets, head.propagation]
data:
  height: 96
  width: 128
  batch_size: 2
  steps: 1
  batches_per_epoch: 1500
  frames_per_video: [200, 3000]
  raw_frames_base: 46
  raw_frames_base_epochs: 2
  raw_frames_cycle: [19, 46, 82]
  num_workers: 1
  max_flow_px: 0.2
pretrain:
  epochs: 1
  lr: 3.0e-4
  lr_gamma: 0.5
  warp_weight: 4.0
  warp_calibrate: [0.375, 0.45]
  warp_teacher: initial-peak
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
