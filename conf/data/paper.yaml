# The paper's protocol: 20 trajectories of 5 s sampled at 50 Hz.
n_trajectories: 20
duration: 5.0
rate: 50.0
# used when mode=active: a random multisine torque per trajectory and coordinate
forcing: {kind: multisine, amplitude: 1.0, n_components: 5, f_min: 0.1, f_max: 2.0}
