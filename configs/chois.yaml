# CHOIS, the baseline: the CHOIS-style transformer denoiser without adapters (paper Table 1/3 row 'CHOIS').
# Overlay on base.yaml (the paper's training and evaluation settings):
#   mamihoi fit  --config configs/base.yaml --config configs/chois.yaml
#   mamihoi test --config configs/base.yaml --config configs/chois.yaml --ckpt_path outputs/chois/checkpoints/last.ckpt
trainer:
  default_root_dir: outputs/chois
model:
  denoiser:
    init_args:
      kha: null
      gapa: null
