# Fine-tuning a simulation-trained model on the sensor domain's small fine-tune split: a lower
# learning rate and few epochs, so the model adapts to the sensors without forgetting the dynamics.
optimizer: adam
lr: 3.0e-4
weight_decay: 0.0
lr_schedule: cosine
batch_size: 256
epochs: 6
patience: 3
grad_clip: 1.0
train_stride: 1
windows_per_epoch: 10000
val_windows: 5000
device: auto
amp: true
num_workers: 0
