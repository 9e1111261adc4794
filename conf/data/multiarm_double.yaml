# Real double pendulum free swing, cart locked (Kaheman et al. 2022, MultiArm-Pendulum;
# see ../shared/data/multiarm_pendulum/README.md). 80001 rows at 1 kHz, 0-80 s.
kind: measured
# relative to the repository root (where lsindy-train runs)
path: ../shared/data/multiarm_pendulum/double_freeswing_concat.csv
time: t
# absolute angles of both links (not relative)
coordinates: [th1, th2]
# the logged dth1 / dth2 are median- and wavelet-filtered, not raw: differentiate the angles
velocities: null
inputs: []
trajectory: null
angles: [th1, th2]
# the file measures from the upward vertical (hanging = π); shift so that 0 is hanging down
offset: {th1: -3.141592653589793, th2: -3.141592653589793}
scale: {}
names: [th1, th2]
windows: null
resample: null
# 1 kHz -> 100 Hz
downsample: 10
# the authors' split: identification rows 0-69341 (t < 69.342 s), validation after
split:
  by: time
  validation: 69.342
min_duration: 0.0
derivative_window: null
