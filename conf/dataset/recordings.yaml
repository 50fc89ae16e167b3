# Recordings you bring (docs/reference.md §3): a folder of files, one experiment each (.mat, .csv, .parquet).
# Map every channel to a column of your files: stored = raw * scale + offset (units: V, A, electrical
# rad/s, N*m). Example overrides for speed in Hz and torque in % of Tn = 25 N*m:
#   'dataset.columns.omega_r.column="n [Hz]"' dataset.columns.omega_r.scale=6.283185307179586
#   (the single quotes keep the shell from splitting the value; Hydra needs the double ones for the brackets)
#   'dataset.columns.torque.column="T [%]"' dataset.columns.torque.scale=0.25
name: recordings
kind: recordings
path: recordings           # folder; relative paths are under the motorsweep root ($MOTORSWEEP_HOME or .)
glob: "*"                  # every matching file must be a readable recording (nothing is skipped)
sample_rate_hz: 250.0      # the declared rate of the main time base; resampled to 250 Hz
rate_tolerance: 0.05       # measured vs declared rate, relative: beyond it the import stops
max_gap: 3.0               # a time step over this many median steps is a gap in the log: the import stops
time_column: null          # main time column (null: samples at sample_rate_hz)
time_scale: 1.0            # time columns x this = seconds (ms: 0.001)
mat_struct: null           # .mat: read the fields of this struct variable
csv_delimiter: ","
refs_fill: copy            # speed_ref/load_ref without a column: copy (omega_r, torque) or zero
columns:                   # per channel: column, scale, offset, time (its own time column, or null)
  u_d: {column: u_d, scale: 1.0, offset: 0.0, time: null}
  u_q: {column: u_q, scale: 1.0, offset: 0.0, time: null}
  i_d: {column: i_d, scale: 1.0, offset: 0.0, time: null}
  i_q: {column: i_q, scale: 1.0, offset: 0.0, time: null}
  omega_r: {column: omega_r, scale: 1.0, offset: 0.0, time: null}
  omega_s: {column: omega_s, scale: 1.0, offset: 0.0, time: null}
  torque: {column: torque, scale: 1.0, offset: 0.0, time: null}
  speed_ref: {column: null, scale: 1.0, offset: 0.0, time: null}
  load_ref: {column: null, scale: 1.0, offset: 0.0, time: null}
seed: 0                    # the split's shuffle
split: {finetune: 0.2, test: 0.8, val_tail: 0.2}   # by file: fine-tune -> train (last 20 % -> val), test
