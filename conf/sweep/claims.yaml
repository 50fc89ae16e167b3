# @package _global_
# The paper's claims as one sweep: each arm (conf/arm/) is one side of a comparison, every arm runs the
# same seeds on the same data and budget, so the claims report pairs them by seed.
#   C1, C2, C5  the 14 models with tv_mse          C3  DiagBiRNN-Skip with mse (diag_mse)
#   C4          DiagBiRNN-Skip scored on the sensor domain as trained (finetune_evaluate) and fine-tuned
#               there (finetune_train); both start from the tv_mse arm's run of the same seed, so that arm
#               comes first and those two last (a job that starts before its source finished fails)
# Within a seed the slowest arms come first, so the two parallel jobs finish together.
# One multi-output model per arm and seed (target=all) at W = 100 keeps the study inside two hours on
# two cores; `make study SCALE=paper` runs the paper's protocol (one model per target) instead.
#   python -m motorsweep sweep=claims   study scale (scale=study)
#   make study                          the sweep, then the report with reports/claims.md
defaults:
  - override /scale: study

sweep: claims
window: 100
target: all

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      seed: 0,1,2
      arm: encdec_diag_birnn_skip,encdec_birnn_skip,encdec_deep,diag_mse,encdec_rnn_skip,encdec_skip,encdec_shallow,lstm_deep,cnn_deep,rnn_deep,ffnn_deep,lstm_shallow,cnn_shallow,rnn_shallow,ffnn_shallow,finetune_evaluate,finetune_train
