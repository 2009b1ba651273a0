# Stage 3 of the built-in model: stage 2 (configs/builtin-tasks.yaml, exported to runs/builtin-tasks/export)
# fine-tuned with the suite rows its masks were empty or wrong on weighted up. On its own training views of
# runs/sim-tasks, stage 2's mean IoU was 0.00 for the fork in the plate (rg25, 47 views), the spoon's handle
# in the bowl (rg26, 39) and the marker pens in the hand over the basket (pp11 place stage, 59), 0.43-0.47 for
# the closet handles (po01, po02) and the butter knife's handle (rg31); every other row's key phrase was
# above 0.5. A check that these views can be learned at all: 40 steps of 8 on the rg25/rg26 views alone
# took their IoU from 0.00 to 0.60.
# 1) stages 1 and 2 as in configs/builtin.yaml and configs/builtin-tasks.yaml, then
#    langservo datagen --out runs/sim-hard --n 700 --seed 4 --image-size 160 --shard-size 50 \
#        --fractions 0.9,0.05,0.05 --task-fraction 1.0 --held-fraction 0.25 --approach-fraction 0.6 \
#        --tasks rg25,rg26,rg31,pp11,po01,po02
# 2) langservo train --config configs/builtin-hard.yaml      (re-run the same command to resume)
# runs/sim-hard: new scenes (seed 4) of those six rows only (start, approach and place views); listed twice,
# with every earlier dataset still in the mix. Headline numbers: runs/sim-builtin's test split, as before.
# Measured and not adopted: listing it six times at lr 2e-4 (test mIoU 0.749, the six rows' split 0.644
# instead of 0.548) marked the fork on 2 of 3 suite starts, but the suite fell from 85.9/82.6% (seeds 0/1)
# to 88.0/76.1%: the place-stage rows got worse (docs/results/RUNS.md, model-v11).
# Also measured and not adopted (model-v12, commit 01ed54a): the fork and spoon drawn in a darker steel, this
# stage on regenerated data plus 400 fork/spoon scenes listed three times, 800 steps: test mIoU 0.757, but
# the fork and the spoon's handle still got no pixel and the suite gave 83.7/78.3%. Likely why these two
# stay empty: the prompt reaches the decoder only through the fused tokens (10x10 at 160 px); a fork inside the
# plate shares the plate's tokens. 40 steps on the fork prompt alone learn it (held views 0.00 -> 0.86),
# 40 steps on the same images with all their prompts ("the plate" too) leave it at 0.03.
data:
  name: mix
  split: train
  negative_prob: 0.15
  parts:
    - {name: sim, root: runs/sim-builtin}
    - {name: sim, root: runs/sim-extra}
    - {name: sim, root: runs/sim-held}
    - {name: sim, root: runs/sim-tasks}
    - {name: sim, root: runs/sim-hard}
    - {name: sim, root: runs/sim-hard}
model:
  pretrained: runs/builtin-tasks/export
evaluation:
  split: test
out_dir: runs/builtin-hard
export_dir: langservo/segmentation/builtin
export_on_stop: true
max_steps: 600
max_minutes: 25
batch_size: 16
micro_batch_size: 8
prompts_per_image: 4
lr: 0.0001
warmup_steps: 20
min_lr_ratio: 0.1
weight_decay: 0.01
precision: auto  # bf16 where the CPU has AMX or AVX512-BF16 (how the built-in was trained), else fp32
torch_threads: 2
num_workers: 0
flip_prob: 0.5
jitter: 0.15
checkpoint_every: 50
keep_checkpoints: 2
log_every: 5
seed: 2
progress: false
known_limits:
  - "The fork lying in the plate (suite row rg25) and the spoon's handle in the bowl (rg26) get no pixel. On 21 new rendered views of the fork in the plate the fork's pixels score a logit of +3.1 for \"the plate\" and -11.5 for \"the fork\": the model takes the fork for part of the plate. It finds cutlery against the table's brown only: a white disc painted under a fork on the table takes the fork's IoU from 0.48 to 0.00 (20 views), and painting the plate around a fork in the plate table-brown takes it from 0.00 to 0.77."
  - "Cutlery phrases share one text embedding: \"the fork\", \"the spoon\" and \"the butter knife\" are at cosine 0.99-1.00, \"the handle of the spoon\" and \"the handle of the butter knife\" at 0.996. \"The handle of the butter knife\" (rg31) marks the whole knife (IoU 0.44 with the handle on two suite starts), and the grasp there closes on nothing (all attempts of suite seeds 0 and 2)."
  - "Fine-tunes measured and not kept (docs/results/RUNS.md): scenes with the cutlery together, a FiLM-conditioned decoder, random table colours, cutlery scenes as 40% of the data at twice the learning rate. None of them made the fork in the plate get a pixel."
  - "On frames rolled a quarter turn (the drawer row's start pose: the fingers close across the horizontal handle) the model takes the closet's door handles for \"the drawer handle\" (IoU 0.26, 0.35, 0.71 with the drawer handle on three suite starts). Model perception therefore turns frames the right way up first where the environment gives `image_up()` (langservo.perception.upright): 0.80, 0.90, 0.94 on the same frames."
notes:
  - "stage 1 is `langservo train --config configs/builtin.yaml` (its folder was exported before runs recorded the file they were read from)"
