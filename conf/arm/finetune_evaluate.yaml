# @package _global_
# Claims study arm (C4): the tv_mse DiagBiRNN-Skip of the same seed trained on the scale's simulated
# dataset (scored as it is on the sensor test split).
defaults:
  - override /model: encdec_diag_birnn_skip
  - override /loss: tv_mse
  - override /dataset: sensor
  - override /trainer: finetune

mode: evaluate
init_from: dataset:${finetune_source}
eval:
  splits: [test]
