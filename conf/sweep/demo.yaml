# @package _global_
# The README's main job at the small scale: all 14 variants at W = 100 on the tiny dataset, one
# multi-output model each (target=all), seconds of training. Proves the pipeline end to end, not the models.
defaults:
  - override /dataset: tiny
  - override /trainer: smoke
  - override /loss: tv_mse

sweep: demo

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model: ffnn_shallow,ffnn_deep,rnn_shallow,rnn_deep,lstm_shallow,lstm_deep,cnn_shallow,cnn_deep,encdec_shallow,encdec_deep,encdec_skip,encdec_rnn_skip,encdec_birnn_skip,encdec_diag_birnn_skip
      window: "100"
      target: all
      seed: "0"
