"""Dynamics: the learned model as equations of motion, integrated and stored.

* :mod:`.model` — :class:`~.model.LagrangianModel`, L, D (and F) and the forward dynamics;
* :mod:`.rollout` — integration from initial states (torchdiffeq), and
  :mod:`.rollout_metrics` to compare a rollout with the truth;
* :mod:`.initial_state` — a rollout's initial state fitted to the positions that follow;
* :mod:`.checkpoint` — ``model.pt``: save and load, without unpickling.
"""
