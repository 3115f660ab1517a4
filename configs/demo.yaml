# The offline demo (`make demo`, `mamihoi demo`): a small MaMi-HOI (KHA + GAPA) trained 1200 steps on the
# CPU on synthetic data in the real FullBodyManipulation format (generated into outputs/demo/data first).
# Overlay on base.yaml: CPU, small sizes, short training, and the library defaults where base.yaml has the
# paper's (gradient accumulation, tail windows, workers). Shipped with the package:
# `mamihoi config copy base.yaml .` and `mamihoi config copy demo.yaml .` write copies to edit.
# Also runnable by hand once the data exist:
#   mamihoi fit  --config configs/base.yaml --config configs/demo.yaml
#   mamihoi test --config configs/base.yaml --config configs/demo.yaml --ckpt_path outputs/demo/run/checkpoints/last.ckpt
# (checkpoints in outputs/demo/run/checkpoints/, each command's logs and config.yaml in outputs/demo/run/logs/version_N/)
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 1200               # 3.7 min at 5.4 steps/s (a quiet 2-core CPU), far longer on shared cores; the step count bounds training
  accumulate_grad_batches: 1
  check_val_every_n_epoch: 1
  limit_val_batches: 0          # no validation during the demo's short training
  log_every_n_steps: 20
  default_root_dir: outputs/demo/run
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: outputs/demo/run
      name: logs
  callbacks:                    # replaces base.yaml's list
    - class_path: lightning.pytorch.callbacks.EMAWeightAveraging
      init_args:
        decay: 0.99
        use_buffers: false
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
        save_top_k: 0
model:
  denoiser:
    init_args:
      backbone:
        dim: 128
        depth: 2
        heads: 4
        dim_head: 32
        ff_dim: 256
        dropout: 0.0             # a short training: no regularisation needed, and dropout is slow on CPU
        bps_hidden: 256
        bps_code_dim: 64
        time_hidden_dim: 128
      gapa:
        geometry_dim: 64
        heads: 2
        dim_head: 32
        psi_hidden: 32
  optimizer:
    init_args:
      lr: 0.001
  val_sampler: null             # the module's default (DPM-Solver++, 20 steps)
  test_sampler:
    init_args:
      sampler: dpmpp
      steps: 20
  evaluation:
    sample_every_n_epochs: 0
    metric_protocol: reference  # contact = middle-finger joints within 5 cm (the paper's 4 mm needs SMPL-X hands)
data:
  root: outputs/demo/data
  windows:
    min_length: 30
  bps:
    workers: 2
  batch_size: 16
  eval_batch_size: 16
  num_workers: 0
  val_split: none
