# Real single pendulum free swing, cart locked (Kaheman et al. 2022, MultiArm-Pendulum;
# see ../shared/data/multiarm_pendulum/README.md). 55001 rows at 1 kHz, 0-55 s.
kind: measured
# relative to the repository root (where lsindy-train runs)
path: ../shared/data/multiarm_pendulum/single_freeswing_concat.csv
time: t
coordinates: [th1]
# the logged dth1 is median- and wavelet-filtered, not raw: differentiate the raw angle
velocities: null
inputs: []
trajectory: null
angles: [th1]
# the file measures from the upward vertical (hanging = π); shift so that 0 is hanging down
offset: {th1: -3.141592653589793}
scale: {}
names: [th1]
windows: null
resample: null
# 1 kHz -> 100 Hz: plenty for a 1.28 Hz swing, and 10x fewer rows to fit
downsample: 10
# the authors' split: identification rows 0-36667 (t < 36.668 s), validation after
split:
  by: time
  validation: 36.668
min_duration: 0.0
derivative_window: null
