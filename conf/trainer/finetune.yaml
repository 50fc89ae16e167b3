# Fine-tuning a simulation-trained model on the sensor domain's small fine-tune split: a lower
# learning rate and few steps (4 epochs x 32 batches of 128), so the model adapts to the sensors
# without forgetting the dynamics it learnt in simulation. min_improvement is the schema's 0: any new best
# counts as an improvement (the study asks 1 %), so a fine-tune's stop label is the stricter one.
optimizer: adam
lr: 5.0e-4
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
