# @package _global_
# Table 4 and its figures: DiagBiRNN-Skip trained on simulation with tv_mse (the loss sweep's runs),
#   mode=evaluate  scored as it is on the sensor domain's test split ("simulated model"),
#   mode=train     fine-tuned on the sensor fine-tune split, then scored on the same test split.
# init_from=dataset:cpu picks, per target and seed, the newest finished run of the same model, window,
# loss, target and seed on the cpu dataset: run sweep=loss (or sweep=encdec) first.
#   python -m motorsweep sweep=finetune                         CPU scale
#   python -m motorsweep sweep=finetune init_from=dataset:sim   paper scale (source trained on sim)
defaults:
  - override /dataset: sensor
  - override /trainer: finetune
  - override /model: encdec_diag_birnn_skip
  - override /loss: tv_mse

sweep: finetune
init_from: dataset:cpu
eval:
  splits: [test]

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      mode: evaluate,train
      window: "100"
      target: i_d,i_q,torque
      seed: "0"
