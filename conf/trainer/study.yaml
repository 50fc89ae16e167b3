# The claims study: Adam at a constant rate that drops 10x after patience/2 epochs without a better
# validation loss, early stopping after `patience` such epochs, and a cap of 50 epochs of 32 batches of
# 128 windows (1,600 steps). From the learning curves (bench/learning_curves.py, README): the rate cut
# brings a 2-3x drop, and the models come within 5 % of their best between steps 1,200 and 1,600.
optimizer: adam
lr: 2.0e-3
weight_decay: 0.0
lr_schedule: plateau
batch_size: 128
epochs: 50
patience: 10
grad_clip: 1.0
train_stride: 1
windows_per_epoch: 4096
val_windows: 2048
device: auto
amp: true
num_workers: 0
