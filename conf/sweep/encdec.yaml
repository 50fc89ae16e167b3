# @package _global_
# Table 2, encoder-decoder rows: the 6 variants at W = 100 (the paper fixes the window there), per target.
#   python -m motorsweep sweep=encdec               CPU scale
#   python -m motorsweep sweep=encdec scale=paper   paper scale
defaults:
  - override /scale: cpu
  - override /loss: tv_mse

sweep: encdec

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model: encdec_shallow,encdec_deep,encdec_skip,encdec_rnn_skip,encdec_birnn_skip,encdec_diag_birnn_skip
      window: "100"
      target: i_d,i_q,torque
      seed: "0"
