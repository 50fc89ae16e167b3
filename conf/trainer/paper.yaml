# Paper scale: full epochs over the 100-h dataset, for a GPU machine.
optimizer: adam
lr: 1.0e-3
weight_decay: 0.0
lr_schedule: plateau
batch_size: 512
epochs: 100
patience: 10
grad_clip: 1.0
train_stride: 5
windows_per_epoch: 2000000
val_windows: 200000
device: auto
amp: true
cpu_amp: false  # true: bf16 autocast on a CPU with bf16 in hardware too (off: float32 on every CPU)
num_workers: 0
