# Real camera-tracked cart-pole with a bang-bang motor voltage command (see
# ../shared/data/cartpole_real/README.md; no licence stated: read in place, never copy).
# 2066 rows, t = 0.015-31.952 s, non-uniform (~65 Hz, median dt 15 ms, a few 1-3 ms steps).
kind: measured
# relative to the repository root (where lsindy-train runs)
path: ../shared/data/cartpole_real/cartpole_data_20260215_191024.csv
time: time
coordinates: [cart_x, angle]
# cart_vx / angle_vel are one-step differences of integers / of the wrapped angle: useless
velocities: null
# the SimpleFOC voltage set-point (−15, 0, +15): a command, its gain to a force is unknown
inputs: [force]
trajectory: null
# wrapped to (−π, π] in the file; the pole spins over the top many times
angles: [angle]
# 0 = pole up in the file; shift by −π so that 0 is hanging down
offset: {angle: -3.141592653589793}
# cart_x stays in pixels: no px -> m scale is known. The free swing suggests ≈ 4 mm/px
# (scale 0.004) if the marker sits at the tip of a uniform rod, but that is a guess
scale: {cart_x: 1.0}
# the package's cart_pendulum system calls its coordinates x and theta
names: [x, theta]
# the excited part (bang-bang input from 3.98 s to 26.75 s); before it the rig is at rest,
# after it the cart is held by stiction while the pole swings
windows: [[3.9, 26.8]]
# stamps jitter (14-17 ms, four steps of 1-3 ms): resample onto the median 15 ms grid
resample: auto
downsample: 1
# validation: the last ~4.8 s of the excited part (t >= 22 s, about 10 bang-bang switches),
# leaving ~18 s (about 80 % of the window) to train on. A later free-swing test could use a
# second config with windows [[26.8, 31.95]]
split:
  by: time
  validation: 22.0
min_duration: 0.0
derivative_window: null
