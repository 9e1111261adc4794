# Measured data from CSV / NPZ files (template; read by lsindy_torch.data.measured.load_measured).
# Selected by data.path=... alone (lsindy-train / lsindy-diagnose data.path=rig.csv
# data.coordinates=[...]), or as data=measured with overrides,
# or copy this file to conf/data/<name>.yaml (see multiarm_single, multiarm_double,
# cartpole_real). Rows in error messages are 1-based data rows, the header not counted.

# measured, not simulated (conf/data/paper.yaml has n_trajectories / duration / rate instead)
kind: measured
# one file or a list of files: CSV with a header row, or NPZ whose arrays are named like
# columns (1-D, one entry per row). Relative paths are relative to the working directory
# (the repository root when lsindy-train runs there; hydra.job.chdir is false).
path: ???
# name of the time column [s]; time must increase strictly within each trajectory
time: t
# position columns, one per generalised coordinate
coordinates: ???
# velocity columns in the same order as coordinates, or null to estimate q̇ from q
# (prefer null when the logged velocities are filtered or one-step differences)
velocities: null
# input columns (actuator commands, known generalised forces): become u (S, n_u)
inputs: []
# a column whose value labels the trajectory: each contiguous run of one value is its own
# segment (time may restart in each). null: each file is one trajectory
trajectory: null
# coordinate columns that are angles: unwrapped (np.unwrap, per trajectory, at the full rate)
angles: []
# {column: value}, applied as (x + offset) * scale, before unwrapping; any column read
# (time, coordinates, velocities, inputs). E.g. offset {th: -3.141592653589793} so that 0 is
# hanging down, scale {x: 0.004} for px -> m. A velocity column is not shifted or scaled
# with its coordinate: give it its own scale.
offset: {}
scale: {}
# new coordinate names (Python identifiers; they become the symbols th1, th1_dot, ...);
# null keeps the column names
names: null
# [[t_start, t_end], ...] (inclusive) time windows to keep; each window of each trajectory
# becomes its own segment. null keeps everything
windows: null
# null: keep the time stamps; a dt [s]: resample every segment onto t0 + k dt;
# auto: resample at the median dt when any step differs from it by more than 1 %.
# Cubic spline for positions / velocities, linear interpolation for inputs.
resample: null
# keep every k-th sample (after resampling); e.g. 10 turns 1 kHz into 100 Hz
downsample: 1
# train / validation split (null validation: everything is training data)
#   validation: auto (default) -> the last 25 % of the segments (at least one) where there
#                     are several, else the last 25 % of the one segment's time
#   by: trajectory -> validation: [segment indices] | a fraction in (0, 1) (the last
#                     segments, at least one) | {fraction: f}
#   by: time       -> validation: t (samples at t >= t are validation) | {time: t} |
#                     {fraction: f} (the last f of each segment's duration). A bare number is
#                     always a time here, since 0.5 could mean either.
split:
  by: auto
  validation: auto
# every segment (train and validation) must last at least this long [s] and have >= 2 samples
min_duration: 0.0
# optional [s]: the differentiator's / weak form's window; a segment shorter is an error
derivative_window: null
