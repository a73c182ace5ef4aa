# Fine-tuning of the shipped weights (fedetr_default.pt, step 3500 re-calibrated) on photographs instead
# of the procedural textures: the 16 photographs and texture images that scikit-image ships in
# skimage/data (astronaut, brick, camera, chelsea, chessboard_GRAY, coffee, coins, grass, gravel, horse,
# moon, motorcycle_left/right, page, rocket, text), 1200 steps at 128x96 on the 2-core CPU (see
# docs/MODEL_CARD.md, "Fine-tuning on photographs"):
#   mkdir -p runs/photos && .venv/bin/python -c "import os, shutil, skimage.data as d; [shutil.copy(os.path.join(os.path.dirname(d.__file__), n), 'runs/photos') for n in 'astronaut.png brick.png camera.png chelsea.png chessboard_GRAY.png coffee.png coins.png grass.png gravel.png horse.png moon.png motorcycle_left.png motorcycle_right.png page.png rocket.jpg text.png'.split()]"
#   fedetr train --config docs/experiments/cpu_photos_finetune.yaml --out runs/ft_photos
#   fedetr train --out runs/ft_photos --export-only --calibrate 0.375/0.45 --weights runs/ft_photos_cal.pt
seed: 1
init_weights: src/fedetr/weights/fedetr_default.pt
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
  scenes: runs/photos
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
