"""Measured-data test sets simulated by an independent engine (MuJoCo), not by lsindy_torch.

Each case is an MJCF model written out below (no geometry-derived inertia: every body's mass,
centre of mass and inertia are given explicitly, so the true Lagrangian is known in closed
form). Trajectories are integrated by MuJoCo at a small time step and sampled every
1/rate s; the CSV holds the positions q, the velocities q̇ and, for the forced cases, the
recorded command, in the format ``lsindy-diagnose data=measured`` reads
(``lsindy_torch/data/measured.py``): one file, a header row, a time column ``t`` that restarts
in each trajectory, and a trajectory-id column ``traj`` (contiguous runs of one value).

Conventions (the package's): angles from the downward vertical, positive so that a body
below its joint moves to +x (MuJoCo hinge axis ``0 -1 0``); L = T − V; absolute angles for
the double pendulum (MuJoCo's elbow hinge measures the relative angle: θ2 = θ1 + q_elbow,
θ̇2 = θ̇1 + q̇_elbow). EL form d/dt ∂L/∂q̇ − ∂L/∂q + ∂D/∂q̇ = τ.

Cases (parameters in ``CASES``; the true L and D in each case's ``truth``):

* ``cartpole_coulomb``: cart M = 1 kg on a slide, uniform pole m = 0.5 kg × l = 1 m
  (centre of mass at l/2, inertia m l²/12 about it), viscous damping b_x = 0.1 N·s/m on the
  slide and b_θ = 0.02 N·m·s on the hinge, Coulomb friction 0.4 N on the slide (MuJoCo
  ``frictionloss``). L = 0.75 ẋ² + 0.25 ẋ θ̇ cos θ + (1/12) θ̇² + 2.4525 cos θ,
  D = 0.05 ẋ² + 0.01 θ̇² + 0.4 |ẋ|.
* ``cartpole_clean``: the same without the Coulomb friction (the control).
* ``double_coulomb``: two uniform links, m1 = 1 kg × l1 = 1 m and m2 = 0.8 kg × l2 = 0.8 m,
  viscous damping 0.1 N·m·s at the shoulder (on θ̇1) and 0.05 N·m·s in the elbow (on the
  relative rate θ̇2 − θ̇1), Coulomb friction 0.3 N·m in the elbow (on θ̇2 − θ̇1).
  L = 0.56667 θ̇1² + 0.085333 θ̇2² + 0.32 θ̇1 θ̇2 cos(θ1 − θ2) + 12.753 cos θ1
  + 3.1392 cos θ2, D = 0.05 θ̇1² + 0.025 (θ̇2 − θ̇1)² + 0.3 |θ̇2 − θ̇1|.
* ``double_clean``: the same without the Coulomb friction (the control).
* ``pendulum_bias``: a uniform rod m = 1 kg × l = 1 m on a hinge (L = (1/6) θ̇² +
  4.905 cos θ), viscous 0.05 N·m·s, driven by a motor with a known multisine torque τ (the
  recorded input column ``tau``, gain 1) plus a constant bias torque +0.2 N·m that is not
  in the recorded input (MuJoCo ``qfrc_applied``).
* ``pendulum_delay``: the same rod and damping, no bias; the motor applies the command
  2 samples (40 ms at 50 Hz) after the recorded one: τ_applied(t) = τ_cmd(t − 2/rate).
* ``pendulum_forced``: the forced rod with neither bias nor delay (a control for the two
  input cases; not required by issue 19).

Multisine: ``N_COMPONENTS`` = 5 sines per trajectory, frequencies U[0.1, 2] Hz, phases
U[0, 2π), weights U(0, 1] normalised so the peak is at most ``amplitude`` = 3 N·m (drawn
here with numpy, not with lsindy_torch.data.forcing). MuJoCo holds ``ctrl`` constant over a
step, so each step's control is the command at the step's midpoint (second order in dt).

**MuJoCo's Coulomb friction is a regularised constraint.** ``frictionloss`` is not a
discontinuous sign(q̇) force: it is a soft constraint force, bounded by the frictionloss
value, that the solver computes each step to drive the joint's velocity to zero with the
constraint's reference dynamics (``solreffriction``, a time constant, and
``solimpfriction``, an impedance). While the joint slides the force is the bound
(|f| = 0.4 N here: ``tests/test_mujoco_sets.py`` checks the energy balance); while the load
is below the bound the joint does not stop exactly but creeps, at a velocity set by the
regularisation (about 1e-3 of the sliding speeds here, see ``stick_fraction``).
``solreffriction`` is set to a time constant of ``FRICTION_TIMECONST`` = 5 ms (MuJoCo's
default is 20 ms) so that the joint sticks promptly; the friction cases are integrated with
RK4 at ``FRICTION_DT`` = 2e-4 s, the others with RK4 at 1e-3 s. Static friction (a sticking
cart while the pole swings) is intended: issue 19 studies it.

Initial states (seeded, ``numpy.random.default_rng(seed)``, trajectory k uses the k-th
draws): cart-pole x0 ~ U[−0.5, 0.5] m, θ0 = ±U[0.4, 1] rad, ẋ0 = ±U[0.3, 1.5] m/s,
θ̇0 ~ U[−1, 1] rad/s (with seed 0 the cart of cartpole_coulomb is stuck on about 19 % of the samples, the elbow of
double_coulomb on about 50 %); double pendulum θ1 ~ U[−1.2, 1.2], θ2 − θ1 ~ U[−1, 1] rad, θ̇1, θ̇2 ~
U[−1.5, 1.5] rad/s; pendulum θ0 ~ U[−1.5, 1.5] rad, θ̇0 ~ U[−1, 1] rad/s.

Noise: ``sigma`` (absolute, in rad, m, rad/s, m/s) Gaussian, independent per channel
(q and q̇) and per sample, from ``default_rng([seed, NOISE_STREAM])``; the recorded command is
not corrupted.

Python use (tests import this file by path, see tests/test_mujoco_sets.py)::

    built = build_case("cartpole_coulomb", sigma=1e-2, seed=0, n_traj=16, duration=10.0,
                       rate=50.0, out_dir="outputs/mujoco")
    built.path            # the CSV
    built.data["q"]       # (n_traj, S, n) arrays; also "qd", "t", "tau", "qacc", ...

Command line (writes <out>/<case>_s<sigma>.csv and a .json with the truth and settings)::

    python scripts/mujoco_sets.py --out outputs/mujoco --sigmas 0,0.01
"""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

G = 9.81
FRICTION_TIMECONST = 0.005  # [s] solreffriction time constant (MuJoCo default 0.02)
FRICTION_DT = 2e-4          # [s] MuJoCo step of the cases with frictionloss
SMOOTH_DT = 1e-3            # [s] MuJoCo step of the others
NOISE_STREAM = 1            # second entry of the noise seed sequence
N_COMPONENTS = 5


# --------------------------------------------------------------------------- the models

def cartpole_mjcf(M=1.0, m=0.5, l=1.0, b_x=0.1, b_theta=0.02, mu_x=0.4, dt=FRICTION_DT,
                  integrator="RK4") -> str:
    ic = m * l**2 / 12.0
    return f"""
<mujoco model="cartpole">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{dt!r}" integrator="{integrator}" gravity="0 0 {-G!r}"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="cart">
      <joint name="slide" type="slide" axis="1 0 0" limited="false" damping="{b_x!r}"
             frictionloss="{mu_x!r}" solreffriction="{FRICTION_TIMECONST!r} 1"/>
      <inertial pos="0 0 0" mass="{M!r}" diaginertia="0.01 0.01 0.01"/>
      <geom type="box" size="0.1 0.05 0.05"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 -1 0" limited="false" damping="{b_theta!r}"/>
        <inertial pos="0 0 {-l / 2!r}" mass="{m!r}" diaginertia="{ic!r} {ic!r} 1e-6"/>
        <geom type="capsule" fromto="0 0 0 0 0 {-l!r}" size="0.01"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def double_mjcf(m1=1.0, l1=1.0, m2=0.8, l2=0.8, b1=0.1, b2=0.05, mu2=0.3, dt=FRICTION_DT,
                integrator="RK4") -> str:
    i1, i2 = m1 * l1**2 / 12.0, m2 * l2**2 / 12.0
    return f"""
<mujoco model="double_pendulum">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{dt!r}" integrator="{integrator}" gravity="0 0 {-G!r}"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="link1">
      <joint name="shoulder" type="hinge" axis="0 -1 0" limited="false" damping="{b1!r}"/>
      <inertial pos="0 0 {-l1 / 2!r}" mass="{m1!r}" diaginertia="{i1!r} {i1!r} 1e-6"/>
      <geom type="capsule" fromto="0 0 0 0 0 {-l1!r}" size="0.01"/>
      <body name="link2" pos="0 0 {-l1!r}">
        <joint name="elbow" type="hinge" axis="0 -1 0" limited="false" damping="{b2!r}"
               frictionloss="{mu2!r}" solreffriction="{FRICTION_TIMECONST!r} 1"/>
        <inertial pos="0 0 {-l2 / 2!r}" mass="{m2!r}" diaginertia="{i2!r} {i2!r} 1e-6"/>
        <geom type="capsule" fromto="0 0 0 0 0 {-l2!r}" size="0.01"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def pendulum_mjcf(m=1.0, l=1.0, b=0.05, dt=SMOOTH_DT, integrator="RK4") -> str:
    ic = m * l**2 / 12.0
    return f"""
<mujoco model="forced_pendulum">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{dt!r}" integrator="{integrator}" gravity="0 0 {-G!r}"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="rod">
      <joint name="hinge" type="hinge" axis="0 -1 0" limited="false" damping="{b!r}"/>
      <inertial pos="0 0 {-l / 2!r}" mass="{m!r}" diaginertia="{ic!r} {ic!r} 1e-6"/>
      <geom type="capsule" fromto="0 0 0 0 0 {-l!r}" size="0.01"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor" joint="hinge" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>"""


# --------------------------------------------------------------------------- the cases

@dataclass(frozen=True)
class Case:
    """One test set: its MJCF family and parameters, what is undeclared, and how it is read."""

    name: str
    system: str                       # cartpole | double | pendulum
    params: dict
    coordinates: tuple[str, ...]
    angles: tuple[str, ...]
    effect: str | None                # the undeclared effect (None: a control)
    effect_coordinate: str | None
    effect_value: float | None
    bias: float = 0.0                 # pendulum: constant torque not in the recorded input
    delay_samples: int = 0            # pendulum: the command acts this many samples late
    amplitude: float = 0.0            # multisine peak [N·m] (0: passive)
    description: str = ""


def _cartpole(mu):
    return dict(M=1.0, m=0.5, l=1.0, b_x=0.1, b_theta=0.02, mu_x=mu,
                dt=FRICTION_DT if mu else SMOOTH_DT)


def _double(mu):
    return dict(m1=1.0, l1=1.0, m2=0.8, l2=0.8, b1=0.1, b2=0.05, mu2=mu,
                dt=FRICTION_DT if mu else SMOOTH_DT)


_PENDULUM = dict(m=1.0, l=1.0, b=0.05, dt=SMOOTH_DT)

CASES: dict[str, Case] = {c.name: c for c in (
    Case("cartpole_coulomb", "cartpole", _cartpole(0.4), ("x", "theta"), ("theta",),
         "coulomb", "x", 0.4, description="passive cart-pole, Coulomb 0.4 N on the slide"),
    Case("cartpole_clean", "cartpole", _cartpole(0.0), ("x", "theta"), ("theta",),
         None, None, None, description="passive cart-pole, viscous only (control)"),
    Case("double_coulomb", "double", _double(0.3), ("theta1", "theta2"), ("theta1", "theta2"),
         "relative_coulomb", "theta1-theta2", 0.3,
         description="double pendulum, Coulomb 0.3 N·m in the elbow (relative rate)"),
    Case("double_clean", "double", _double(0.0), ("theta1", "theta2"), ("theta1", "theta2"),
         None, None, None, description="double pendulum, viscous only (control)"),
    Case("pendulum_bias", "pendulum", dict(_PENDULUM), ("theta",), ("theta",),
         "bias", "theta", 0.2, bias=0.2, amplitude=3.0,
         description="forced pendulum, undeclared bias +0.2 N·m"),
    Case("pendulum_delay", "pendulum", dict(_PENDULUM), ("theta",), ("theta",),
         "input_delay", "theta", 2.0, delay_samples=2, amplitude=3.0,
         description="forced pendulum, command acting 2 samples late"),
    Case("pendulum_forced", "pendulum", dict(_PENDULUM), ("theta",), ("theta",),
         None, None, None, amplitude=3.0, description="forced pendulum (control)"),
)}


def truth(case: Case | str) -> dict[str, Any]:
    """The true L, D (sympy strings in the package's symbols), coefficients per library term
    name, and the generalised masses (mean-free closed forms)."""
    case = CASES[case] if isinstance(case, str) else case
    p = case.params
    if case.system == "cartpole":
        M, m, l = p["M"], p["m"], p["l"]
        kin = {"x_dot**2": (M + m) / 2, "theta_dot*x_dot*cos(theta)": m * l / 2,
               "theta_dot**2": m * l**2 / 6}
        pot = {"cos(theta)": m * G * l / 2}
        L = (f"{kin['x_dot**2']!r}*x_dot**2 + {kin['theta_dot*x_dot*cos(theta)']!r}*x_dot*"
             f"theta_dot*cos(theta) + {kin['theta_dot**2']!r}*theta_dot**2 + "
             f"{pot['cos(theta)']!r}*cos(theta)")
        D = f"{p['b_x'] / 2!r}*x_dot**2 + {p['b_theta'] / 2!r}*theta_dot**2"
        if p["mu_x"]:
            D += f" + {p['mu_x']!r}*Abs(x_dot)"
        mass = {"x": M + m, "theta": m * l**2 / 3}
    elif case.system == "double":
        m1, l1, m2, l2 = p["m1"], p["l1"], p["m2"], p["l2"]
        a = m1 * l1**2 / 6 + m2 * l1**2 / 2
        b = m2 * l2**2 / 6
        c = m2 * l1 * l2 / 2
        kin = {"theta1_dot**2": a, "theta2_dot**2": b,
               "theta1_dot*theta2_dot*cos(theta1)*cos(theta2)": c,
               "theta1_dot*theta2_dot*sin(theta1)*sin(theta2)": c}
        pot = {"cos(theta1)": (m1 * l1 / 2 + m2 * l1) * G, "cos(theta2)": m2 * l2 / 2 * G}
        L = (f"{a!r}*theta1_dot**2 + {b!r}*theta2_dot**2 + {c!r}*theta1_dot*theta2_dot*"
             f"cos(theta1 - theta2) + {pot['cos(theta1)']!r}*cos(theta1) + "
             f"{pot['cos(theta2)']!r}*cos(theta2)")
        D = (f"{p['b1'] / 2!r}*theta1_dot**2 + {p['b2'] / 2!r}*(theta2_dot - theta1_dot)**2")
        if p["mu2"]:
            D += f" + {p['mu2']!r}*Abs(theta2_dot - theta1_dot)"
        mass = {"theta1": 2 * a, "theta2": 2 * b}
    else:
        m, l = p["m"], p["l"]
        kin = {"theta_dot**2": m * l**2 / 6}
        pot = {"cos(theta)": m * G * l / 2}
        L = f"{kin['theta_dot**2']!r}*theta_dot**2 + {pot['cos(theta)']!r}*cos(theta)"
        D = f"{p['b'] / 2!r}*theta_dot**2"
        mass = {"theta": m * l**2 / 3}
    return {"lagrangian": L, "dissipation": D, "kinetic": kin, "potential": pot,
            "mass_diagonal_constant": mass, "bias": case.bias,
            "delay_samples": case.delay_samples,
            "effect": case.effect, "effect_coordinate": case.effect_coordinate,
            "effect_value": case.effect_value}


def mjcf(case: Case | str, **overrides) -> str:
    """The case's MJCF string, with parameter ``overrides`` (e.g. ``mu_x=0, b_x=0``)."""
    case = CASES[case] if isinstance(case, str) else case
    p = {**case.params, **overrides}
    return {"cartpole": cartpole_mjcf, "double": double_mjcf,
            "pendulum": pendulum_mjcf}[case.system](**p)


# --------------------------------------------------------------------------- simulation

@dataclass(frozen=True)
class MultisineCommand:
    """τ(t) = Σ_k a_k sin(2π f_k t + φ_k) (one coordinate)."""

    amplitudes: np.ndarray
    frequencies: np.ndarray
    phases: np.ndarray

    @classmethod
    def draw(cls, rng: np.random.Generator, amplitude: float, n: int = N_COMPONENTS,
             f_min: float = 0.1, f_max: float = 2.0) -> "MultisineCommand":
        f = rng.uniform(f_min, f_max, size=n)
        phi = rng.uniform(0.0, 2 * np.pi, size=n)
        w = 1.0 - rng.uniform(size=n)
        return cls(amplitude * w / w.sum(), f, phi)

    def __call__(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)[..., None]
        return (self.amplitudes * np.sin(2 * np.pi * self.frequencies * t + self.phases)).sum(-1)


def initial_state(case: Case, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) in MuJoCo's joint coordinates (the elbow relative)."""
    if case.system == "cartpole":
        x0, th0 = rng.uniform(-0.5, 0.5), rng.choice([-1.0, 1.0]) * rng.uniform(0.4, 1.0)
        xd0 = rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 1.5)
        return np.array([x0, th0]), np.array([xd0, rng.uniform(-1.0, 1.0)])
    if case.system == "double":
        th1, rel = rng.uniform(-1.2, 1.2), rng.uniform(-1.0, 1.0)
        w1, w2 = rng.uniform(-1.5, 1.5, size=2)
        return np.array([th1, rel]), np.array([w1, w2 - w1])
    return np.array([rng.uniform(-1.5, 1.5)]), np.array([rng.uniform(-1.0, 1.0)])


def _to_output(case: Case, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray):
    """MuJoCo joint coordinates → the output coordinates (absolute angles)."""
    if case.system == "double":
        A = np.array([[1.0, 0.0], [1.0, 1.0]])
        return qpos @ A.T, qvel @ A.T, qacc @ A.T
    return qpos, qvel, qacc


def simulate_case(case: Case | str, n_traj: int = 16, duration: float = 10.0,
                  rate: float = 50.0, seed: int = 0, record_every: int | None = None,
                  **overrides) -> dict[str, np.ndarray]:
    """Exact (noise-free) trajectories of ``case``.

    Returns arrays ``t`` (n_traj, S), ``q``/``qd``/``qdd`` (n_traj, S, n) in the output
    coordinates (``qdd``: MuJoCo's own acceleration at the sample, from ``mj_forward``),
    ``tau`` (n_traj, S) the recorded command and ``tau_applied`` (n_traj, S) the motor's
    applied torque at the samples (forced cases), ``energy`` (n_traj, S) MuJoCo's
    potential + kinetic energy. ``overrides``: MJCF parameters (e.g. ``mu_x=0``), and
    ``bias`` / ``delay_samples`` / ``amplitude`` / ``dt``.
    """
    import mujoco

    case = CASES[case] if isinstance(case, str) else case
    extra = {k: overrides.pop(k) for k in ("bias", "delay_samples", "amplitude")
             if k in overrides}
    bias = extra.get("bias", case.bias)
    delay = extra.get("delay_samples", case.delay_samples) / rate
    amplitude = extra.get("amplitude", case.amplitude)
    model = mujoco.MjModel.from_xml_string(mjcf(case, **overrides))
    model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    data = mujoco.MjData(model)
    dt = model.opt.timestep
    per_sample = int(round(1.0 / (rate * dt)))
    if abs(per_sample * dt * rate - 1.0) > 1e-9:
        raise ValueError(f"1/rate = {1 / rate} s is not a multiple of the step {dt} s")
    n_samples = int(round(duration * rate)) + 1
    forced = case.system == "pendulum"
    rng = np.random.default_rng(seed)
    states = [initial_state(case, rng) for _ in range(n_traj)]
    commands = [MultisineCommand.draw(rng, amplitude) if forced else None
                for _ in range(n_traj)]
    n = model.nv
    out = {k: np.zeros((n_traj, n_samples, n)) for k in ("q", "qd", "qdd")}
    out.update(t=np.tile(np.arange(n_samples) / rate, (n_traj, 1)),
               tau=np.zeros((n_traj, n_samples)), tau_applied=np.zeros((n_traj, n_samples)),
               energy=np.zeros((n_traj, n_samples)))
    for k, ((qpos0, qvel0), u) in enumerate(zip(states, commands)):
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.qvel[:] = qpos0, qvel0
        if bias:
            data.qfrc_applied[0] = bias
        qpos, qvel, qacc = (np.zeros((n_samples, n)) for _ in range(3))
        for s in range(n_samples):
            t = s / rate
            data.time = t
            if forced:  # the applied torque at the sample, for qacc and the record
                data.ctrl[0] = u(t - delay)
                out["tau"][k, s] = u(t)
            mujoco.mj_forward(model, data)
            qpos[s], qvel[s], qacc[s] = data.qpos, data.qvel, data.qacc
            out["energy"][k, s] = data.energy.sum()
            if forced:
                out["tau_applied"][k, s] = data.actuator_force[0]
            if s == n_samples - 1:
                break
            if forced:
                for i in range(per_sample):  # the command at each step's midpoint
                    data.ctrl[0] = u(data.time + dt / 2 - delay)
                    mujoco.mj_step(model, data)
            else:
                mujoco.mj_step(model, data, per_sample)
        out["q"][k], out["qd"][k], out["qdd"][k] = _to_output(case, qpos, qvel, qacc)
    if not forced:
        del out["tau"], out["tau_applied"]
    return out


def stick_fraction(data: dict, coordinate: int = 0, threshold: float = 5e-3) -> float:
    """Fraction of samples with |q̇_coordinate| below ``threshold`` (stuck)."""
    return float(np.mean(np.abs(data["qd"][..., coordinate]) < threshold))


# --------------------------------------------------------------------------- noise and files

def add_noise(data: dict, sigma: float, seed: int) -> dict:
    """Independent Gaussian noise of std ``sigma`` on every q and q̇ channel and sample."""
    out = dict(data)
    if sigma:
        rng = np.random.default_rng([seed, NOISE_STREAM])
        out["q"] = data["q"] + sigma * rng.standard_normal(data["q"].shape)
        out["qd"] = data["qd"] + sigma * rng.standard_normal(data["qd"].shape)
    return out


def columns(case: Case | str) -> dict[str, Any]:
    """The CSV's columns, as the ``data=measured`` keys name them."""
    case = CASES[case] if isinstance(case, str) else case
    return {"time": "t", "trajectory": "traj", "coordinates": list(case.coordinates),
            "velocities": [f"{c}_dot" for c in case.coordinates], "angles": list(case.angles),
            "inputs": ["tau"] if case.system == "pendulum" else []}


def write_csv(case: Case | str, data: dict, path: str | Path) -> Path:
    case = CASES[case] if isinstance(case, str) else case
    cols = columns(case)
    names = ["t", "traj", *cols["coordinates"], *cols["velocities"], *cols["inputs"]]
    blocks = []
    for k in range(data["t"].shape[0]):
        block = [data["t"][k][:, None], np.full((data["t"].shape[1], 1), k), data["q"][k],
                 data["qd"][k]]
        if cols["inputs"]:
            block.append(data["tau"][k][:, None])
        blocks.append(np.hstack(block))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.vstack(blocks), delimiter=",", header=",".join(names), comments="",
               fmt="%.12g")
    return path


@dataclass
class Built:
    case: Case
    sigma: float
    seed: int
    path: Path | None
    data: dict = field(repr=False)
    settings: dict = field(default_factory=dict)


def build_case(name: str, sigma: float = 0.0, seed: int = 0, n_traj: int = 16,
               duration: float = 10.0, rate: float = 50.0, out_dir: str | Path | None = None,
               exact: dict | None = None, **overrides) -> Built:
    """Simulate ``name``, add noise ``sigma`` (seeded by ``seed``), and write
    ``<out_dir>/<name>_s<sigma>.csv`` with a ``.json`` beside it (truth, settings, seeds)
    when ``out_dir`` is given. The same seed gives the same trajectories at every σ
    (``exact``: those trajectories, from :func:`simulate_case` with the same arguments, to
    skip simulating them again)."""
    case = CASES[name]
    if exact is None:
        exact = simulate_case(case, n_traj, duration, rate, seed, **overrides)
    data = add_noise(exact, sigma, seed)
    settings = {"case": name, "description": case.description, "sigma": sigma, "seed": seed,
                "n_traj": n_traj, "duration": duration, "rate": rate,
                "params": {**case.params, **overrides}, "amplitude": case.amplitude,
                "columns": columns(case), "truth": truth(case),
                "mjcf": mjcf(case, **{k: v for k, v in overrides.items()
                                      if k not in ("bias", "delay_samples", "amplitude")})}
    if case.system == "cartpole":
        settings["cart_stick_fraction"] = stick_fraction(exact, 0)
    if case.system == "double":
        rel = {"qd": exact["qd"][..., 1:] - exact["qd"][..., :1]}
        settings["elbow_stick_fraction"] = stick_fraction(rel, 0)
    path = None
    if out_dir is not None:
        path = write_csv(case, data, Path(out_dir) / f"{name}_s{sigma:g}.csv")
        path.with_suffix(".json").write_text(json.dumps(settings, indent=2) + "\n")
    return Built(case, sigma, seed, path, data, settings)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs/mujoco"))
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--sigmas", default="0,0.01")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-traj", type=int, default=16)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=50.0)
    args = ap.parse_args()
    for name in args.cases.split(","):
        exact = simulate_case(name, args.n_traj, args.duration, args.rate, args.seed)
        for sigma in (float(s) for s in args.sigmas.split(",")):
            b = build_case(name, sigma, args.seed, args.n_traj, args.duration, args.rate,
                           args.out, exact=exact)
            extra = {k: v for k, v in b.settings.items() if k.endswith("stick_fraction")}
            print(f"{b.path} {extra}", flush=True)


if __name__ == "__main__":
    main()
