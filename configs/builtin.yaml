# The built-in model: a compact CLIPU2Net trained from scratch on the simulated referring dataset.
# 1) langservo datagen --out runs/sim-builtin --n 4000 --seed 0 --image-size 160 --shard-size 100
#    langservo datagen --out runs/sim-held --n 600 --seed 1 --image-size 160 --shard-size 50 --held-fraction 1.0
#    langservo datagen --out runs/sim-extra --n 3000 --seed 2 --image-size 160 --shard-size 100 --fractions 0.9,0.05,0.05
# 2) langservo train --config configs/builtin.yaml      (re-run the same command to resume)
# The end of the run evaluates on the held-out test splits and writes runs/builtin/export/, which
# configs/builtin-tasks.yaml (stage 2) fine-tunes into langservo/segmentation/builtin/
# (headline numbers: runs/sim-builtin's test split; runs/sim-held's are reported beside them).
# runs/sim-held holds place-stage views (the carried object in the hand over its container), listed
# three times so that they make about a fifth of the images. runs/sim-extra is more scenes like
# runs/sim-builtin's (other seed). Each batch entry is one image with up to 4 of its phrases
# (prompts_per_image): the image is encoded once for all of them.
data:
  name: mix
  split: train
  negative_prob: 0.15
  parts:
    - {name: sim, root: runs/sim-builtin}
    - {name: sim, root: runs/sim-extra}
    - {name: sim, root: runs/sim-held}
    - {name: sim, root: runs/sim-held}
    - {name: sim, root: runs/sim-held}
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
export_dir: runs/builtin/export
export_on_stop: true
max_steps: 4400
max_minutes: 178
batch_size: 16
micro_batch_size: 8
prompts_per_image: 4
lr: 0.0005
warmup_steps: 60
min_lr_ratio: 0.02
weight_decay: 0.01
precision: auto  # bf16 where the CPU has AMX or AVX512-BF16 (how the built-in was trained), else fp32
torch_threads: 2
num_workers: 0
flip_prob: 0.5
jitter: 0.15
checkpoint_every: 50
keep_checkpoints: 2
log_every: 5
seed: 0
progress: false
notes:
  - "one fresh run of this file (4400 steps of 16 images with up to 4 phrases each, 2 threads, lr 5e-4 with 60 warm-up steps and cosine annealing to 1e-5); it was started with max_steps 4800, stopped at step 210 and resumed from step 200 with 4400 (the cosine lr of those first 200 steps differs from this schedule by under 0.1%)"
