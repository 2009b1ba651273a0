# The built-in model: a compact CLIPU2Net trained from scratch on the simulated referring dataset.
# 1) langservo datagen --out runs/sim-builtin --n 4000 --seed 0 --image-size 160 --shard-size 100
# 2) langservo train --config configs/builtin.yaml      (re-run the same command to resume)
# The end of the run evaluates on the held-out test split and writes langservo/segmentation/builtin/.
data:
  name: sim
  root: runs/sim-builtin
  split: train
  negative_prob: 0.15
model:
  compact:
    image_size: 160
    vision_width: 192
    vision_layers: 6
    text_width: 128
    text_layers: 4
    projection_dim: 128
    rsu_channels: 16
    rsu_mid: 8
  build_tokenizer: true
  tokenizer_vocab_size: 1024
evaluation:
  split: test
out_dir: runs/builtin
export_dir: langservo/segmentation/builtin
export_on_stop: true
max_steps: 900
max_minutes: 88
batch_size: 32
micro_batch_size: 16
lr: 0.0005
warmup_steps: 60
min_lr_ratio: 0.02
weight_decay: 0.01
precision: bf16
torch_threads: 1
num_workers: 0
flip_prob: 0.5
jitter: 0.15
checkpoint_every: 50
keep_checkpoints: 2
log_every: 5
seed: 0
progress: false
