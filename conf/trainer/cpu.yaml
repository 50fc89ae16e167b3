# CPU scale: short training a laptop finishes (an epoch is a random subset of the training windows).
optimizer: adam
lr: 1.0e-3
weight_decay: 0.0
lr_schedule: cosine
batch_size: 256
epochs: 8
patience: 3
grad_clip: 1.0
train_stride: 1
windows_per_epoch: 20000
val_windows: 10000
device: auto
amp: true
num_workers: 0
