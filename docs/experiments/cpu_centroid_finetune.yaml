# Fine-tuning of the step-3500 weights with the heat-centroid loss (pretrain.centroid_weight, see
# fedetr.train.losses.heat_centroid_loss) beside the focal loss, 1200 steps at 128x96 on the 2-core CPU:
# the 7x7 heat centroid the detector reads is trained to sit on each instant's sub-pixel corner
# (docs/MODEL_CARD.md, "Fine-tuning with the heat-centroid loss"). The starting file is in the repository's history:
#   mkdir -p runs && git show d9d691e:src/fedetr/weights/fedetr_default.pt > runs/step3500.pt
#   fedetr train --config docs/experiments/cpu_centroid_finetune.yaml --out runs/ft_centroid
#   fedetr train --out runs/ft_centroid --export-only --calibrate 0.375/0.45 --weights runs/ft_centroid1200.pt
seed: 4
init_weights: runs/step3500.pt
data:
  height: 96
  width: 128
  batch_size: 2
  steps: 1
  batches_per_epoch: 1200
  frames_per_video: [200, 3000]
  raw_frames_base: 46
  raw_frames_base_epochs: 2
  raw_frames_cycle: [19, 46, 82]
  num_workers: 1
  max_flow_px: 0.2
pretrain:
  epochs: 1
  lr: 1.25e-4
  lr_gamma: 0.5
  centroid_weight: 3.0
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
