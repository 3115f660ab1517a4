# Fine-tune the adapters on a trained baseline: the full MaMi-HOI model is built from a CHOIS checkpoint
# (MaMiHOI.from_baseline: backbone weights loaded, KHA's trainable copy initialised from the loaded blocks, every
# adapter output zero so the model starts exactly as the baseline) and only the adapters are trained.
# Overlay on base.yaml, whose denoiser sizes must be the baseline's (defaults: the paper's):
#   mamihoi fit --config configs/base.yaml --config configs/chois.yaml             # or bring your own baseline
#   mamihoi fit --config configs/base.yaml --config configs/finetune_adapters.yaml --model.init_from_baseline PATH/TO/baseline.ckpt
# 100k steps is our choice, not the paper's.
trainer:
  max_steps: 100000
  default_root_dir: outputs/finetune_adapters
model:
  init_from_baseline: outputs/chois/checkpoints/last.ckpt
  train_only_adapters: true
