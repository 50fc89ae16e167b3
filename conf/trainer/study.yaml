# The claims study: Adam at 2e-3 on a cosine schedule to zero over 20 epochs of 32 batches of 128 windows
# (640 steps, the two-hour budget on two cores), early stopping after 6 epochs that each bring less than
# 1 % over the last improving one. A run that reaches the cap counts as converged (stopped=plateau) when
# its last 2 epochs brought less than 1 % each; otherwise it is marked as capped (stopped=epochs).
# Why this budget: README, "What the study finds" (bench/learning_curves.py).
# A longer cap (trainer.epochs=40) wants trainer.patience=40 too: over 40 epochs the rate stays high long
# enough for patience 6 to stop the CNNs and FFNNs on a noisy validation loss before the schedule anneals.
optimizer: adam
lr: 2.0e-3
weight_decay: 0.0
lr_schedule: cosine
batch_size: 128
epochs: 20
patience: 6
min_improvement: 0.01
plateau_epochs: 2
grad_clip: 1.0
train_stride: 1
windows_per_epoch: 4096
val_windows: 2048
device: auto
amp: true
cpu_amp: false  # true: bf16 autocast on a CPU with bf16 in hardware too (off: float32 on every CPU)
num_workers: 0
