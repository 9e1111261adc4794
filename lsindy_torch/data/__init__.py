"""Data: the trajectory container and where trajectories come from.

* :mod:`.trajectories` — :class:`~.trajectories.Trajectories`, the container every layer
  above takes;
* :mod:`.simulate` — trajectories of a :class:`~lsindy_torch.systems.MechanicalSystem`,
  with known inputs from :mod:`.forcing`;
* :mod:`.measured` — recordings read from CSV / NPZ files;
* :mod:`.noise` — measurement noise added to simulated data.
"""
