# The sensor-domain surrogate (docs/reference.md §3): one fixed "real" motor, 10 operating conditions x 120 s,
# the measurement chain of a test bench. Stages in their fixed order (motorsweep/data/sensor.py):
# motor, thermal, dead_time (in the plant) -> current_sensors, current_noise, current_adc,
# speed_encoder, torque (on the drive's 4-kHz samples), then the log (4-ms means), then spikes (on the
# logged rows). Switch one off: dataset.sensors.spikes.enabled=false
name: sensor
kind: sensor
seed: 0
n_experiments: 10          # operating conditions; the last operating.n_sweeps sweep the speed
duration_s: 120.0          # each (10 x 120 s = 1200 s; the paper recorded 1207 s)
split: {finetune: 0.2, test: 0.8, val_tail: 0.2}   # 2 fine-tune (stored as train, their last 20 % as val) / 8 test
motor:                     # the real motor: factors on the nominal one, drawn once from seed
  enabled: true
  rs: [0.8, 1.2]
  rr: [0.7, 1.3]
  lm: [0.9, 1.1]
  j: [0.5, 3.0]            # log-uniform
  friction_viscous_max: 0.004   # N*m per mechanical rad/s
  friction_coulomb_max: 0.4     # N*m
  saturation: false
thermal:                   # R(T) = R20 (1 + 0.0039 (T - 20)), tau dT/dt = T_amb + R_th P_cu - T
  enabled: true
  temp_start_c: 30.0
  temp_ambient_c: 25.0
  tau_s: 900.0
  r_k_per_w: 0.15
  chain: true              # the session in order: each experiment starts where the previous ended
dead_time: {enabled: true, voltage_v: 4.0, band_a: 0.2}
operating:
  speed_min_hz: 10.0       # electrical
  speed_max_hz: 68.0
  n_sweeps: 2
  sweep_period_s: 40.0
  load_levels: [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2]   # of Tn, in a seeded order per experiment
  load_ramp_s: 0.5
  start_ramp_s: 2.0
  constant_power_above_hz: 50.0
sensors:
  current_sensors: {enabled: true, gain_error_max: 0.02, offset_max_a: 0.1, gains: null, offsets_a: null}
  current_noise: {enabled: true, sigma_a: 0.03}
  current_adc: {enabled: true, bits: 12, range_a: 30.0}
  speed_encoder: {enabled: true, counts_per_rev: 4096, noise_rad_s: 0.2}
  torque: {enabled: true, source: estimate, meter_bandwidth_hz: 50.0, meter_offset_nm: 0.2, meter_noise_nm: 0.1}
  spikes: {enabled: true, probability: 2.0e-4, amplitude: {i_d: 4.0, i_q: 4.0, omega_r: 20.0, torque: 8.0}}
sim:                       # overrides of motorsweep.sim's SimConfig
  logging: {mode: average}  # 4-ms means of the chain's 4-kHz samples, as the simulator logs (sample: the last one)
  load: {clip_fraction: 0.9}  # under the drive's limit: an overhauling load cannot take over the weaker plant
