# Fine-tune the decoder on your own labelled photos (a COCO instances file), the backbone frozen as in the paper.
#   langservo train --config configs/finetune-coco.yaml        (re-run the same command to resume)
#   langservo eval --model runs/finetune-coco/export --dataset coco --root data/my-objects/images \
#       --annotations data/my-objects/instances.json --split test
# The export folder is a model folder like any other: --model runs/finetune-coco/export for segment, servo,
# suite and eval. Labels: data/my-objects/images/*.jpg and instances.json as COCO writes it (polygons or RLE);
# phrases come from the category names ("mug" -> "the mug"; underscores become spaces), from an annotation's
# own "phrases" list, or from the phrase file below; an annotation's "parent" (the id of the whole object's
# annotation) makes it a part: "the handle of the mug" (see langservo/data/labelled.py). A Labelme folder
# works the same way: data: {name: labelme, root: data/my-labelme-folder}.
# split: train holds every 5th image (file-name order) out as the test split that export evaluates on;
# with separate files, annotations: data/my-objects/instances_{split}.json.
data:
  name: coco
  root: data/my-objects/images
  split: train
  negative_prob: 0.2  # phrases of categories absent from the image, with an empty target
  options:
    annotations: data/my-objects/instances.json
    # phrases: data/my-objects/phrases.yaml   # {mug: [the mug, the coffee mug], handle: [the handle of the {parent}]}
model:
  # The starting model folder: "builtin" is the package's built-in model (trained on rendered images only);
  # give the paper's model folder (real CLIP ViT-B/16) when you have it, or any exported folder.
  pretrained: builtin
  freeze_backbone: true  # only the fusion and decoder learn
evaluation:
  split: test
out_dir: runs/finetune-coco
export_dir: runs/finetune-coco/export
export_on_stop: true
max_steps: 300
max_minutes: 60
batch_size: 8
micro_batch_size: 8
prompts_per_image: 4  # each batch entry is one photo with up to 4 of its phrases, encoded once
lr: 0.0005  # the paper's (frozen CLIP); on README's ARC 2017 photo 30 steps at 2e-4 fitted nothing
warmup_steps: 20
min_lr_ratio: 0.05
weight_decay: 0.01
precision: auto
flip_prob: 0.5
jitter: 0.15
checkpoint_every: 50
keep_checkpoints: 2
log_every: 10
seed: 0
progress: false
notes:
  - "fine-tuned on your own labelled photos with configs/finetune-coco.yaml (backbone frozen)"
