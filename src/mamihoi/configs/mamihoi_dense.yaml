# MaMi-HOI with dense GAPA: one geometry token per BPS basis point (1024) instead of one global token.
# Overlay on base.yaml (the paper's training and evaluation settings):
#   mamihoi fit  --config configs/base.yaml --config configs/mamihoi_dense.yaml
#   mamihoi test --config configs/base.yaml --config configs/mamihoi_dense.yaml --ckpt_path outputs/mamihoi_dense/checkpoints/last.ckpt
trainer:
  default_root_dir: outputs/mamihoi_dense
model:
  denoiser:
    init_args:
      gapa:
        tokens: dense
