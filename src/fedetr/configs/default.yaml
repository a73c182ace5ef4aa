# The release's schedule (spec/training.md): stage (a) 30 epochs of consistency + peaky with the
# stepped lr/alpha schedule, then stage (b) one epoch of consistency + consistency-weighted peaky.
# Sized for GPUs: 180x240, batch 2 streams per device, truncated BPTT over 10 windows.
seed: 0
model: {}                      # fedetr.nn.FeDeTrConfig overrides (default: the released architecture)
data:
  height: 180
  width: 240
  batch_size: 2                # streams per device
  steps: 10                    # windows per batch = truncated-BPTT length
  batches_per_epoch: 2600
  frames_per_video: [200, 6000]    # video length in simulator sub-frames
  raw_frames_base: 46          # raw frames per window (motion per step) ...
  raw_frames_base_epochs: 8    # ... for the first 8 epochs and the last one,
  raw_frames_cycle: [19, 46, 82]   # otherwise cycle[epoch % 3]
  num_workers: 4
  scenes: null                 # folder of images (e.g. COCO train2017), null: built-in scenes
  exposure: [0.2, 0.6]         # blur exposure, fraction of the window
  gamma: [0.1, 0.5, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 2.0, 2.5, 4.0, 6.0]
  pepper_probability: 0.5
  pepper_rate: 0.0005
  randomize_noise: true
  max_flow_px: 0.4             # motion per sub-frame: the release's 1 px at ~640 px, resized to 240
loss:
  patch: 30
  stride: 15
  window: 31
  include_pad: false           # true: the release's zero-padded peaky means
stage_a:
  epochs: 30
  lr: 3.0e-4
  alpha: 0.25
  milestones: [6, 12, 18]
  lr_gamma: 0.75
  alpha_gamma: 2.0
stage_b:
  epochs: 1
  lr: 3.0e-4
  alpha: 2.0
trainer:
  accelerator: auto
  devices: 1
  num_nodes: 1
  strategy: auto
  precision: 32-true
  checkpoint_every_n_steps: 200
  log_every_n_steps: 10
  threads: 0
  progress_bar: true
  max_steps: -1
