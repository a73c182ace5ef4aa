# Fine-tuning of the step-3500 weights with the paper's own stage (a) loss, L_consist + alpha L_peaky,
# 900 steps at 128x96 on the 2-core CPU: the consistency between each heatmap and the previous one,
# warped by the true homography, is what asks the released network to move its keypoints with the
# events inside a frame interval (docs/MODEL_CARD.md, "Fine-tuning with the paper's stage (a) loss").
# The starting file is in the repository's history:
#   mkdir -p runs && git show d9d691e:src/fedetr/weights/fedetr_default.pt > runs/step3500.pt
#   fedetr train --config docs/experiments/cpu_consistency_finetune.yaml --out runs/ft_consist
#   fedetr train --out runs/ft_consist --export-only --calibrate 0.375/0.45 --weights runs/ft_consist900.pt
seed: 5
init_weights: runs/step3500.pt
data:
  height: 96
  width: 128
  batch_size: 2
  steps: 1
  batches_per_epoch: 900
  frames_per_video: [200, 3000]
  raw_frames_base: 46
  raw_frames_base_epochs: 2
  raw_frames_cycle: [19, 46, 82]
  num_workers: 1
  max_flow_px: 0.2
stage_a:
  epochs: 1
  lr: 5.0e-5
  alpha: 0.25
  milestones: []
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
