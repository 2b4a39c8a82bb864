# SegFormer-B0 for UAV frames, as in the paper: 512 x 512 input, ImageNet initialisation,
# 50 epochs with the backbone frozen at batch 32, then 200 epochs unfrozen at batch 8;
# AdamW (lr 1e-4, weight decay 1e-2) with cosine annealing.
model: segformer
num_classes: 7
input_size: 512
sampling: frame   # UAV frames are fed whole, resized to input_size
schema: mafs-uav
stages:
  - {name: frozen, epochs: 50, batch_size: 32, freeze_encoder: true}
  - {name: unfrozen, epochs: 200, batch_size: 8, freeze_encoder: false}
lr: 1.0e-4
weight_decay: 1.0e-2
warmup_epochs: 1
loss: ce+dice
class_weights: true
val_every: 5
seed: 0
workers: 2
amp: true
max_device_batch: 0
pretrained: null   # e.g. ./weights/mit-b0.safetensors (the Hugging Face nvidia/mit-b0 file)
