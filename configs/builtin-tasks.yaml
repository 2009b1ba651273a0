# Stage 2 of the built-in model: the stage-1 model (configs/builtin.yaml, exported to runs/builtin/export)
# fine-tuned with more weight on the suite's own scenes. Stage 1 saw suite-task layouts in 40% of
# runs/sim-builtin's scenes only, and its masks were weakest exactly there: the fork on the grey plate and
# the spoon's handle in the bowl got no pixel above threshold on most training views of those tasks.
# 1) stage 1 as in configs/builtin.yaml, then
#    langservo datagen --out runs/sim-tasks --n 3000 --seed 3 --image-size 160 --shard-size 100 \
#        --fractions 0.9,0.05,0.05 --task-fraction 1.0 --held-fraction 0.25 --approach-fraction 0.6
# 2) langservo train --config configs/builtin-tasks.yaml      (re-run the same command to resume)
# It exports to runs/builtin-tasks/export, which configs/builtin-hard.yaml (stage 3) fine-tunes into the package.
# runs/sim-tasks: every scene a suite task: a quarter in a place stage, and 60% of the others seen part of the
# way along the grasp stage's approach (the target near the fingers, large, partly hidden), a view that the
# start poses never show and where stage 1 dropped the closet handle; it is listed twice and the
# stage-1 data stay in the mix so that random scenes are not forgotten. The headline test split is still
# runs/sim-builtin's (listed first), so the numbers compare with stage 1's.
data:
  name: mix
  split: train
  negative_prob: 0.15
  parts:
    - {name: sim, root: runs/sim-builtin}
    - {name: sim, root: runs/sim-extra}
    - {name: sim, root: runs/sim-held}
    - {name: sim, root: runs/sim-tasks}
    - {name: sim, root: runs/sim-tasks}
model:
  pretrained: runs/builtin/export
evaluation:
  split: test
out_dir: runs/builtin-tasks
export_dir: runs/builtin-tasks/export
export_on_stop: true
max_steps: 1400
max_minutes: 60
batch_size: 16
micro_batch_size: 8
prompts_per_image: 4
lr: 0.0002
warmup_steps: 30
min_lr_ratio: 0.05
weight_decay: 0.01
precision: auto  # bf16 where the CPU has AMX or AVX512-BF16 (how the built-in was trained), else fp32
torch_threads: 2
num_workers: 0
flip_prob: 0.5
jitter: 0.15
checkpoint_every: 50
keep_checkpoints: 2
log_every: 5
seed: 1
progress: false
notes:
  - "stage 1 is `langservo train --config configs/builtin.yaml` (its folder was exported before runs recorded the file they were read from)"
