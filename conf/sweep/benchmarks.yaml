# @package _global_
# Table 2, benchmark rows: the 8 benchmark networks over the paper's window sweep, one single-output
# model per target (the paper's protocol); each model runs the windows it accepts (the CNNs need W >= 52).
#   python -m motorsweep sweep=benchmarks               CPU scale (dataset cpu, trainer cpu)
#   python -m motorsweep sweep=benchmarks scale=paper   paper scale (a GPU machine)
#   python -m motorsweep sweep=benchmarks seed=0,1,2    seeds as a sweep axis
defaults:
  - override /scale: cpu
  - override /loss: tv_mse

sweep: benchmarks
skip_unsupported_window: true

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model: ffnn_shallow,ffnn_deep,rnn_shallow,rnn_deep,lstm_shallow,lstm_deep,cnn_shallow,cnn_deep
      window: 5,10,15,20,25,30,50,100,150,200
      target: i_d,i_q,torque
      seed: "0"
