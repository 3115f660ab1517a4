# Ablation '+ KHA': the baseline with the kinematic harmony adapter only (paper Table 3).
# Overlay on base.yaml (the paper's training and evaluation settings):
#   mamihoi fit  --config configs/base.yaml --config configs/mamihoi_no_gapa.yaml
#   mamihoi test --config configs/base.yaml --config configs/mamihoi_no_gapa.yaml --ckpt_path outputs/mamihoi_no_gapa/checkpoints/last.ckpt
trainer:
  default_root_dir: outputs/mamihoi_no_gapa
model:
  denoiser:
    init_args:
      gapa: null
