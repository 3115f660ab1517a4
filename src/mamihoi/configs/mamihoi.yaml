# MaMi-HOI, the paper's full model (CHOIS backbone + KHA + GAPA): overlay on base.yaml, which is that model.
#   mamihoi fit     --config configs/base.yaml --config configs/mamihoi.yaml
#   mamihoi test    --config configs/base.yaml --config configs/mamihoi.yaml --ckpt_path outputs/mamihoi/checkpoints/last.ckpt
#   mamihoi predict --config configs/base.yaml --config configs/mamihoi.yaml --ckpt_path outputs/mamihoi/checkpoints/last.ckpt
trainer:
  default_root_dir: outputs/mamihoi
