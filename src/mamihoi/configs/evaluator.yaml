# The text-motion evaluator behind FID and R-precision (paper App. B.1, "HOI-BiGRU"): a BiGRU over the 216 HOI
# channels of each frame and an MLP over the frozen CLIP text feature, trained contrastively (CHOIS t2m_eval).
#   mamihoi fit  --config configs/evaluator.yaml
#   mamihoi test --config configs/evaluator.yaml --ckpt_path outputs/evaluator/checkpoints/last.ckpt
# The test reports the evaluator's own R-precision on ground-truth test windows (chance: k/32).
# Its checkpoint is what mamihoi.lightning.PerceptualMetrics(evaluator_ckpt=...) loads in a diffusion test.
# Train it on the same data (and the same text_pretrained CLIP weights) as the models it will score.
seed_everything: 0
trainer:
  accelerator: auto
  devices: auto
  max_epochs: 300               # the text-to-motion evaluator's training length
  gradient_clip_val: 0.5        # TextMotionMatchTrainer clips gradient norms at 0.5
  check_val_every_n_epoch: 10
  log_every_n_steps: 50
  default_root_dir: outputs/evaluator
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
        save_top_k: 0
model:
  class_path: mamihoi.lightning.evaluator.EvaluatorModule
  init_args:
    motion_hidden: 1024         # BiGRU width; movement encoder 512 -> 512; co-embedding 512 (CHOIS sizes)
    coemb_dim: 512
    lr: 0.0001
    margin: 10.0
    pool_size: 32               # R-precision: 1 matched + 31 mismatched
data:
  root: data/FullBodyManipulation
  windows:
    length: 120
    full_test_windows: true
  text:
    model_name: ViT-B-32
    pretrained: null             # path to CLIP ViT-B/32 weights (open_clip_pytorch_model.bin); null = random tower
  batch_size: 32
  eval_batch_size: 32
  num_workers: 4
