# The paper's settings and full model (CHOIS backbone + KHA + GAPA) on FullBodyManipulation: every other config
# is an overlay on this file that states only its difference, composed by giving both:
#   mamihoi fit  --config configs/base.yaml --config configs/mamihoi_no_kha.yaml    (an ablation: see its header)
#   mamihoi fit  --config configs/base.yaml                                         (the full model, in outputs/base)
#   mamihoi test --config configs/base.yaml --ckpt_path outputs/base/checkpoints/last.ckpt Checkpoints go to <default_root_dir>/checkpoints/ (a
# fresh fit refuses that folder once it holds some: resume with --ckpt_path, or set --trainer.default_root_dir);
# each command's logs and full resolved config.yaml to <default_root_dir>/lightning_logs/. "{default_root_dir}" in
# an output_dir below is replaced by trainer.default_root_dir, so an overlay moves every output by setting that.
# Paper settings: batch 32 x 2 accumulation, Adam 2e-4, EMA 0.995, 400k steps, 1000-step DDPM at test.
# Several GPUs / machines: add --trainer.devices N --trainer.num_nodes M --trainer.strategy ddp
# (keep the effective batch of 64 by lowering accumulate_grad_batches or data.batch_size).
seed_everything: 0
trainer:
  accelerator: auto
  devices: auto
  precision: 32-true
  max_steps: 400000
  accumulate_grad_batches: 2
  check_val_every_n_epoch: 10
  log_every_n_steps: 50
  default_root_dir: outputs/base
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
        output_dir: "{default_root_dir}/predict"
        preview: true
        max_previews: 16
    - class_path: mamihoi.lightning.callbacks.MetricsWriter
      init_args:
        output_dir: "{default_root_dir}"
model:
  denoiser:
    class_path: mamihoi.models.MaMiHOI
    init_args:
      backbone:
        # the released layers (paper Table 5 says GELU; both releases use ReLU)
        activation: relu
        attention_bias: true
      kha:
        injection: attention         # KHA residual inside each layer, after attention (the release)
        input_proj: true             # KHA's copy has its own input projection (the release's deep copy)
        waypoint_time_fusion: first  # frame 0's waypoint embedding on the copy's time token (paper Sec. 3.3)
      gapa:
        tokens: global               # one geometry token: the BPS code projected (the paper's mode)
  objective:                    # the released training script's loss weights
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
  evaluation:
    sample_every_n_epochs: 5
    val_sample_batches: 1
  guidance:
    release: false              # true: the released reconstruction guidance at test/predict (paper sampling)
data:
  root: data/FullBodyManipulation
  windows:
    length: 120
    min_length: 1                # the release keeps training tail windows down to one frame
    full_test_windows: true      # test on sequences with a full window only, as the release
    canonical_heading: root_x    # the release's canonical frame (rotate_at_frame_w_obj)
  bps:
    frame: random                # --use_random_frame_bps: BPS and rotation channels at a random frame
    target: vertices             # BPS offsets to the nearest mesh vertex, as the release
  text:
    model_name: ViT-B-32
    pretrained: null             # path to CLIP ViT-B/32 weights (open_clip_pytorch_model.bin); null = random tower
  batch_size: 32
  eval_batch_size: 32
  num_workers: 4
