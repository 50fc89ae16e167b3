# The claims study: Adam at a constant rate that drops 10x after patience/2 epochs without a better
# validation loss, early stopping after `patience` such epochs, and a step cap; an epoch is 32 batches
# of 128 windows. The cap and patience come from the learning curves (bench/learning_curves.py).
optimizer: adam
lr: 2.0e-3
weight_decay: 0.0
lr_schedule: plateau
batch_size: 128
epochs: 40
patience: 8
grad_clip: 1.0
train_stride: 1
windows_per_epoch: 4096
val_windows: 2048
device: auto
amp: true
num_workers: 0
