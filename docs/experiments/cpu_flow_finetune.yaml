# EXPERIMENT (docs/MODEL_CARD.md, "Fine-tuning the motion path"): the shipped weights' motion extractor and
# offset predictors only (everything else frozen), with the deformable steps' mean offsets supervised by the
# true image motion (pretrain.flow_weight, fedetr.train.losses.offset_flow_loss) beside the focal loss,
# 128x96 on the 2-core CPU.
#   fedetr train --config docs/experiments/cpu_flow_finetune.yaml --out runs/ft_flow
#   fedetr train --out runs/ft_flow --export-only --calibrate 0.375/0.45 --weights runs/ft_flow.pt
seed: 7
init_weights: src/fedetr/weights/fedetr_default.pt
trainable: [head.motion, head.offsets]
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
  max_flow_px: 0.2
pretrain:
  epochs: 1
  lr: 3.0e-4
  lr_gamma: 0.5
  flow_weight: 10.0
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
