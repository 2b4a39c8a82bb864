# U-Net with a VGG16 encoder for satellite maps, as in the paper: 256 x 256 input, a
# handful of labelled maps, scale/rotate/crop/flip augmentation, ImageNet initialisation.
model: unet
num_classes: 7
input_size: 256
sampling: tile   # maps are segmented in tiles at their own resolution
schema: mafs-sat
batch_norm: false
stages:
  - {name: frozen, epochs: 20, batch_size: 16, freeze_encoder: true}
  - {name: unfrozen, epochs: 80, batch_size: 8, freeze_encoder: false}
lr: 1.0e-4
weight_decay: 1.0e-2
warmup_epochs: 1
loss: ce+dice
class_weights: true
val_every: 5
seed: 0
workers: 2
amp: true
pretrained: null   # e.g. ./weights/vgg16-397923af.pth (a torchvision VGG16 state dict)
