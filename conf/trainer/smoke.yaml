# Seconds-long training for tests and the demo: proves the pipeline, not the model.
optimizer: adam
lr: 3.0e-3
lr_schedule: none
batch_size: 64
epochs: 2
patience: 2
grad_clip: 1.0
train_stride: 5
windows_per_epoch: 512
val_windows: 256
device: auto
amp: true
cpu_amp: false  # true: bf16 autocast on a CPU with bf16 in hardware too (off: float32 on every CPU)
num_workers: 0
threads: 1
progress: false
