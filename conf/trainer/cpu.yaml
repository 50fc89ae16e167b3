# CPU scale: short training a laptop finishes in seconds per run (an epoch is a random subset of the
# training windows): 4 epochs x 32 batches of 128.
optimizer: adam
lr: 2.0e-3
weight_decay: 0.0
lr_schedule: cosine
batch_size: 128
epochs: 4
patience: 2
grad_clip: 1.0
train_stride: 1
windows_per_epoch: 4096
val_windows: 2048
device: auto
amp: true
cpu_amp: false  # true: bf16 autocast on a CPU with bf16 in hardware too (off: float32 on every CPU)
num_workers: 0
