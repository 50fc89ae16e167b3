# @package _global_
# Claims study arm (C4): the tv_mse DiagBiRNN-Skip of the same seed trained on the scale's simulated
# dataset (fine-tuned on the sensor fine-tune split, then scored on the sensor test split).
defaults:
  - override /model: encdec_diag_birnn_skip
  - override /loss: tv_mse
  - override /dataset: sensor
  - override /trainer: finetune

mode: train
init_from: dataset:${finetune_source}
eval:
  splits: [test]
