# Errors-in-variables correction (lsindy_torch/identification/eiv.py): the selected terms
# re-estimated from normal equations of the measured signals corrected by
# simulation–extrapolation (SIMEX): `draws` copies with the noise added once more (0: off).
# On by default (10 draws); eiv=none: off.
draws: 10
sigma_q: null            # noise std of q (null: estimated from the data, per coordinate)
sigma_qd: null           # ... of q̇
signals: auto            # auto: the measured signals where q̇ is measured, the smoothed ones where it is estimated; measured; smoothed
