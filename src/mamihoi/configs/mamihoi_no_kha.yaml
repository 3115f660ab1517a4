# Ablation '+ GAPA': the baseline with the geometry-aware proximity adapter only (paper Table 3).
# Overlay on base.yaml (the paper's training and evaluation settings):
#   mamihoi fit  --config configs/base.yaml --config configs/mamihoi_no_kha.yaml
#   mamihoi test --config configs/base.yaml --config configs/mamihoi_no_kha.yaml --ckpt_path outputs/mamihoi_no_kha/checkpoints/last.ckpt
trainer:
  default_root_dir: outputs/mamihoi_no_kha
model:
  denoiser:
    init_args:
      kha: null
