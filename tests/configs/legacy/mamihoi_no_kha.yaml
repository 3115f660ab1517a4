# Ablation '+ GAPA': the baseline with the geometry-aware proximity adapter only (paper Table 3).
# Same training and evaluation settings as configs/mamihoi.yaml (the paper's):
#   mamihoi fit  --config configs/mamihoi_no_kha.yaml
#   mamihoi test --config configs/mamihoi_no_kha.yaml --ckpt_path outputs/mamihoi_no_kha/checkpoints/last.ckpt
seed_everything: 0
trainer:
  accelerator: auto
  devices: auto
  precision: 32-true
  max_steps: 400000
  accumulate_grad_batches: 2
  check_val_every_n_epoch: 10
  log_every_n_steps: 50
  default_root_dir: outputs/mamihoi_no_kha
  callbacks:
    - class_path: lightning.pytorch.callbacks.EMAWeightAveraging
      init_args:
        decay: 0.995
        update_every_n_steps: 10     # the reference updates its EMA every 10 optimiser steps
        use_buffers: false           # only parameters: the model's buffers are fixed tables
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        filename: "{step}"
        every_n_train_steps: 10000
        save_top_k: -1
        save_last: true
    - class_path: mamihoi.lightning.callbacks.HOIPredictionWriter
      init_args:
        output_dir: outputs/mamihoi_no_kha/predict
        preview: true
        max_previews: 16
    - class_path: mamihoi.lightning.callbacks.MetricsWriter
      init_args:
        output_dir: outputs/mamihoi_no_kha
model:
  denoiser:
    class_path: mamihoi.models.MaMiHOI
    init_args:
      use_kha: false
      use_gapa: true
      gapa_tokens: global
      # the released layers (paper Table 5 says GELU; both releases use ReLU)
      activation: relu
      attention_bias: true
  contact_weight: 1.0
  fk_weight: 0.5
  object_points_weight: 1.0
  optimizer:
    class_path: torch.optim.Adam
    init_args:
      lr: 0.0002
  val_sampler:
    class_path: mamihoi.diffusion.DiffusionSampler
    init_args:
      sampler: dpmpp
      steps: 20
  test_sampler:
    class_path: mamihoi.diffusion.DiffusionSampler
    init_args:
      sampler: ddpm
      steps: 1000
  sample_every_n_epochs: 5
  val_sample_batches: 1
  release_guidance: false       # true: the released reconstruction guidance at test/predict (paper sampling)
data:
  root: data/FullBodyManipulation
  window: 120
  min_window_length: 1         # the release keeps training tail windows down to one frame
  full_test_windows: true      # test on sequences with a full window only, as the release
  canonical_heading: root_x    # the release's canonical frame (rotate_at_frame_w_obj)
  bps_frame: random            # --use_random_frame_bps: BPS and rotation channels at a random frame
  bps_target: vertices         # BPS offsets to the nearest mesh vertex, as the release
  batch_size: 32
  eval_batch_size: 32
  num_workers: 4
  text_model_name: ViT-B-32
  text_pretrained: null        # path to CLIP ViT-B/32 weights (open_clip_pytorch_model.bin); null = random tower
