"""Regression: the linear equations in the coefficients that the identification solves.

* :mod:`.euler_lagrange` — the rows Θ of the Euler–Lagrange residual (strong form) and
  their normal equations;
* :mod:`.weak_form` — the same integrated against test functions over windows (no q̈);
* :mod:`.normal_equations` — ΘᵀΘ, Θᵀτ in the configured form, over all data or per
  group of rows;
* :mod:`.rows` — the rows themselves, per sample or window (bootstrap, diagnosis);
* :mod:`.held_rates` — rows of a joint held by static friction, projected out;
* :mod:`.anchor` — the scale of L fixed by a mean generalised mass;
* :mod:`.hygiene` — the candidate libraries cleaned of terms the equations cannot tell
  apart.
"""
