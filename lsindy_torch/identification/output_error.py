"""Output-error refinement of the selected coefficients (``FitConfig.output_error``).

The regression estimates the coefficients from the equations of motion evaluated on
estimated q̇ (and, in the strong form, q̈): noise in those regressors costs variance, and
a smoother's bias costs accuracy. Once the support is fixed, the maximum-likelihood
estimate for white measurement noise on q (and q̇) is the *output-error* one: the
coefficients, and an initial state per time window, that make the model's own trajectories
pass closest to the measured samples,

    min over x_S, z_w   Σ_w Σ_s Σ_i ((y_i(t_ws) − ŷ_i(t_ws; x_S, z_w)) / σ_i)²,

with ŷ the model of coefficients c(x_S) (the fit's scaled free terms on the support S,
through its anchor) integrated by RK4 over each window w of ``output_error_horizon``
seconds (back to back, every trajectory cut into windows, the last one shorter, so that a
chaotic system or a slightly wrong model is never integrated for long) from its own initial state
z_w = (q, q̇)(t_w0); y the measured q (and q̇ where it is measured), σ_i their noise levels
(:func:`lsindy_torch.identification.eiv.noise_std`). The regression's estimate and the
smoothed state are the starting point; a Levenberg–Marquardt iteration solves the problem,
the window states eliminated by their Schur complement (each state moves only its own
window's samples).

By itself the refinement does not change the support; the likelihood tests on top of it
do, each comparing costs (noise units) with a margin: damping added on rates with none
(``output_error_add``), damping laws swapped (``output_error_swaps``; a rate's several laws
consolidated into one first), Lagrangian terms added where the fit still misfits
(``output_error_add_lagrangian``, also where the windows could not be lengthened to whole
trajectories; the damping tests repeated after each term kept), terms dropped
(``output_error_prune``), in that order. With ``output_error.screen`` a trial of a swap or
an addition is run only where its score statistic (:func:`scores`, one linearisation for
all the trials of a round) says it could pass its margin. The refinement is kept only when its first stage
converges to a finite cost below the start's; the report says why not otherwise. The
coefficient uncertainties are then the Gauss–Newton ones, (JᵀJ)⁻¹ scaled by the residual variance per degree of freedom.

Why a second integrator beside the torchdiffeq rollout (``dynamics/rollout.py``): the
Jacobians here are forward differences, every perturbed coefficient vector and window
state one member of a single batch with its own coefficients (``coef`` ``(B, K)``). That
needs (1) one fixed step sequence for all members, on the grid of the measured samples:
an adaptive controller would choose different steps for a perturbed member, and its step
changes would enter the differences as noise of the size of its tolerance; (2) per-member
coefficients, where a torchdiffeq function has one set of parameters; (3) windows of
0.5 s and more, for which a fixed RK4 step per sample is accurate to the noise
(``output_error_substeps`` refines it, and the add-Lagrangian test checks its misfit at
twice the substeps). The rollout needs the opposite: long horizons at a set tolerance,
and guards that stop on a singular mass matrix or a blow-up. Both integrate the same
equations, M(q) q̈ = f(q, q̇) of the selected terms (``dynamics.terms.TermDynamics`` here,
``LagrangianModel`` there), and ``tests/test_output_error.py`` checks that both give the
same M and f.

The trials of one test (the rival laws of a rate, the candidate L terms) are independent
fits on the same windows: :func:`trial_fits` runs them as generators of the simulations
they need (:func:`_lm_steps`) and simulates a round of their requests as one batch of the
union of their terms (:func:`_drive_together`). At a few hundred members a right-hand side
costs mostly its ops' overhead, so a chunk of k trials costs little more than one; each
trial's result is the one it gets alone, to rounding.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
import torch

from ..data.trajectories import Trajectories
from ..dynamics.terms import TermDynamics, spd_solve_columns
from ..dynamics.rollout_metrics import wrapped_difference
from .config import FitConfig
from .cv_rollout import rollout_windows
from .eiv import noise_std
from .problem import ScaledProblem


__all__ = ["output_error_refit"]


def _interp_rows(v: torch.Tensor | None, i: int, w: float) -> torch.Tensor | None:
    """``v`` ``(c, B, S)`` interpolated between samples i and i + 1: ``(c, B)``."""
    return None if v is None else (1 - w) * v[..., i] + w * v[..., i + 1]


def _simulate(dyn: TermDynamics, forces, coef: torch.Tensor, z0: torch.Tensor,
              rel: Sequence[float], tau: torch.Tensor | None, u: torch.Tensor | None,
              t0: torch.Tensor, substeps: int) -> torch.Tensor:
    """States ``(B, S, 2n)`` on the relative grid ``rel`` (S floats) from ``z0`` ``(B, 2n)``
    by RK4 (``substeps`` per sample interval), coefficients ``coef`` ``(R, K)``: one set
    per consecutive block of B / R members (R = B: one per member); ``tau`` ``(B, S, n)``,
    ``u`` ``(B, S, n_u)`` interpolated linearly in between; ``t0`` ``(B,)`` the windows'
    absolute start times."""
    n = dyn.n
    lc = dyn.p + dyn.h
    B = z0.shape[0]
    # buffers made once, and their row views: the entries, and each RK4 stage's
    # derivative (k1..k4 live together), q̇ copied into its first n rows and M⁻¹f
    # written into the last n (at a few hundred members every op's overhead counts)
    entries = z0.new_empty(n * n + n, B)
    entry_rows = entries.unbind(0)
    stages = [z0.new_empty(2 * n, B) for _ in range(4)]
    stage_rows = [(k[:n], k.unbind(0)[n:]) for k in stages]
    terms = dyn.bind(coef[:, :lc], B, out=entries)  # the coefficients folded in once
    # the intermediate stages' states, where the equations read them without a copy
    stage_z = terms.state if terms.state is not None else z0.new_empty(2 * n, B)
    F = (coef[:, lc:].repeat_interleave(B // coef.shape[0], dim=0)
         if forces is not None else None)

    nn2 = n * n
    # the state in rows, (2n, B): every op below runs on contiguous rows of the batch
    tau_t = None if tau is None else tau.permute(2, 0, 1)                # (n, B, S)
    u_t = None if u is None else u.permute(2, 0, 1)

    def rhs(z, i, w, s, stage):
        terms(z)                                                # into entries (n² + n, B)
        ta = _interp_rows(tau_t, i, w)
        if ta is not None or forces is not None:
            f = entries[nn2:]
            if ta is not None:
                f = f + ta
            if forces is not None:
                f = f + forces.generalised_force(F, z[:n].T, z[n:].T,
                                                 _interp_rows(u_t, i, w).T if u is not None
                                                 else None, t0 + s).T
            rows = (*entry_rows[:nn2], *f.unbind(0))
        else:
            rows = entry_rows
        rates, acc = stage_rows[stage]
        rates.copy_(z[n:])
        spd_solve_columns(rows[:nn2], rows[nn2:], out=acc)
        return stages[stage]

    out = z0.new_empty(len(rel), 2 * n, B)
    z = z0.T.contiguous()
    out[0] = z
    for i in range(len(rel) - 1):
        h = (rel[i + 1] - rel[i]) / substeps
        for k in range(substeps):
            a = k / substeps
            s0 = rel[i] + k * h
            k1 = rhs(z, i, a, s0, 0)
            k2 = rhs(torch.add(z, k1, alpha=0.5 * h, out=stage_z), i, a + 0.5 / substeps,
                     s0 + 0.5 * h, 1)
            k3 = rhs(torch.add(z, k2, alpha=0.5 * h, out=stage_z), i, a + 0.5 / substeps,
                     s0 + 0.5 * h, 2)
            k4 = rhs(torch.add(z, k3, alpha=h, out=stage_z), i, a + 1.0 / substeps, s0 + h, 3)
            # z + h/6 (k1 + 2 k2 + 2 k3 + k4), in four ops
            z = torch.add(z, torch.add(k1 + k4, k2 + k3, alpha=2.0), alpha=h / 6)
        out[i + 1] = z
    return out.permute(2, 0, 1).contiguous()                            # (B, S, 2n)


# the forward differences' step, relative to a coefficient's size and to a state's spread:
# their truncation error (about this fraction of the Jacobian) is far below what a
# Gauss–Newton step needs, their rounding (eps / step) too; central differences cost
# twice the members for a Jacobian the steps do not need
_REL_STEP = 1e-6


class _Batch:
    """Windows on one relative grid: ``(segment, trajectory, start, stop)`` per window,
    targets ``y`` ``(B, S, c)``, inputs, start times."""

    def __init__(self, seg_index: int, seg: Trajectories, measured: Trajectories, windows,
                 use_qd: bool, dtype, device=None):
        self.seg = seg_index
        self.windows = windows
        ks = [k for k, _, _ in windows]
        idx = [np.arange(i0, i1) for _, i0, i1 in windows]
        as_t = lambda a: torch.as_tensor(np.stack(a), dtype=dtype, device=device)
        self.rel = (seg.t[ks[0]][idx[0]] - seg.t[ks[0]][idx[0][0]]).tolist()
        self.t0 = as_t([seg.t[k][i[0]] for k, i in zip(ks, idx)])
        y = [measured.q[k][i] for k, i in zip(ks, idx)]
        if use_qd:
            y = [np.concatenate([a, measured.qd[k][i]], axis=-1) for a, k, i in zip(y, ks, idx)]
        self.y = as_t(y)                                                  # (B, S, c)
        self.tau = as_t([seg.tau[k][i] for k, i in zip(ks, idx)]) if seg.tau is not None else None
        self.u = as_t([seg.u[k][i] for k, i in zip(ks, idx)]) if seg.u is not None else None

    def __len__(self) -> int:
        return len(self.windows)


class _Problem:
    """The output-error problem over batches of windows: residuals and their Jacobians."""

    def __init__(self, dyn, forces, coef_of, batches, sigma, n, angles, substeps, dz,
                 terms: tuple[int, ...]):
        self.dyn, self.forces, self.coef_of, self.batches = dyn, forces, coef_of, batches
        self.sigma, self.n, self.angles, self.substeps, self.dz = (sigma, n, angles,
                                                                   substeps, dz)
        self.terms = terms  # the model's terms (ascending), the columns of coef_of's value
        self.admissible = None  # xs ↦ bool, the constraint LM steps keep (see OutputErrorSetting)

    def simulate(self, b: _Batch, coef: torch.Tensor, z0: torch.Tensor, reps: int = 1):
        """States of ``reps`` copies of the batch's windows from ``z0`` ``(reps·B, 2n)``,
        copy r with the coefficients ``coef[r]`` (``coef`` ``(reps, K)``)."""
        rep = lambda v: None if v is None else v.repeat(reps, *([1] * (v.dim() - 1)))
        return _simulate(self.dyn, self.forces, coef, z0, b.rel, rep(b.tau), rep(b.u),
                         rep(b.t0), self.substeps)

    def residuals(self, b: _Batch, sim: torch.Tensor, reps: int = 1) -> torch.Tensor:
        """Weighted residuals ``(reps·B, S, c)`` of simulated states ``(reps·B, S, 2n)``."""
        y = b.y.repeat(reps, 1, 1)
        n = self.n
        d = wrapped_difference(y[..., :n], sim[..., :n], self.angles)
        if y.shape[-1] > n:
            d = torch.cat([d, sim[..., n:] - y[..., n:]], dim=-1)
        return d / self.sigma

    def cost(self, xs: torch.Tensor, zs: Sequence[torch.Tensor]) -> float:
        return self.cost_and_states(xs, zs)[0]

    def cost_and_states(self, xs: torch.Tensor, zs: Sequence[torch.Tensor]):
        """(cost, the simulated states of every batch); the states are cut short when the
        cost is not finite (the first batch that is not ends the sum: inf)."""
        coef = self.coef_of(xs)[None]
        total, sims = 0.0, []
        for b, z in zip(self.batches, zs):
            sim = self.simulate(b, coef, z)
            sims.append(sim)
            v = float((self.residuals(b, sim) ** 2).sum())
            if not math.isfinite(v):
                return math.inf, sims
            total += v
        return total, sims

    def perturbations(self, xs: torch.Tensor):
        """The forward-difference members at ``xs`` ``(p,)``: their coefficients
        ``(T + 1, K)`` and state offsets ``(T + 1, 2n)`` (member 0 unperturbed, then one
        step along each of the T = p + 2n directions), and the steps ``(T,)``."""
        p, s2 = xs.numel(), 2 * self.n
        T = p + s2
        hx = _REL_STEP * xs.abs().clamp_min(1e-3 * float(xs.abs().max().clamp_min(1e-12)))
        dX = torch.zeros(T + 1, p, dtype=xs.dtype, device=xs.device)
        dZ = torch.zeros(T + 1, s2, dtype=xs.dtype, device=xs.device)
        idx = torch.arange(p, device=xs.device)
        dX[1 + idx, idx] = hx
        jdx = torch.arange(s2, device=xs.device)
        dZ[1 + p + jdx, jdx] = self.dz
        coefs = torch.stack([self.coef_of(xs + d) for d in dX])           # (T + 1, K)
        return coefs, dZ, torch.cat([hx, self.dz])

    def linearise(self, xs: torch.Tensor, zs: Sequence[torch.Tensor], with_cost: bool = False):
        """Gauss–Newton blocks at (xs, zs): H = JₓᵀJₓ ``(p, p)``, g = Jₓᵀr ``(p,)``, and per
        batch (JzᵀJz ``(B, 2n, 2n)``, JzᵀJₓ ``(B, 2n, p)``, Jzᵀr ``(B, 2n)``). The p
        coefficient directions and the 2n state directions (each applied to every window at
        once: a window's residuals depend on its own state only) by forward differences.
        ``with_cost``: (cost, blocks, states) instead, the cost and the simulated states
        those of the batch's unperturbed member (:meth:`cost_and_states` at (xs, zs))."""
        kind = "lin_cost" if with_cost else "lin"
        return _simulate_requests(self.dyn, self.forces, self.terms, [(self, kind, xs, zs)])[0]

    def states(self, xs: torch.Tensor, zs: Sequence[torch.Tensor]):
        """The simulated states ``(B, S, 2n)`` of every batch."""
        coef = self.coef_of(xs)[None]
        return [self.simulate(b, coef, z) for b, z in zip(self.batches, zs)]


class _GaussNewtonSums:
    """The sums of :meth:`_Problem.linearise`, batch by batch: ``add`` the residuals
    ``(reps·B, S, c)`` and states of one batch's T + 1 members (member 0 first); with
    ``steps`` None, of one member: the cost and states only."""

    def __init__(self, p: int, steps: torch.Tensor | None):
        self.p, self.steps = p, steps
        self.blocks, self.sims, self.cost = [], [], 0.0
        if steps is not None:
            self.H = steps.new_zeros(p, p)
            self.g = steps.new_zeros(p)

    def add(self, r: torch.Tensor, sim: torch.Tensor):
        T = 0 if self.steps is None else self.steps.numel()
        B = r.shape[0] // (T + 1)
        self.sims.append(sim[:B])
        v = float((r[:B] ** 2).sum())
        self.cost = self.cost + v if math.isfinite(v) else math.inf
        if self.steps is None:
            return
        p = self.p
        r = r.reshape(T + 1, B, -1)
        J = ((r[1:] - r[:1]) / self.steps[:, None, None]).permute(1, 2, 0)
        r0 = r[0]
        Jx, Jz = J[..., :p], J[..., p:]                                  # (B, R, ·)
        self.H += torch.einsum("bri,brj->ij", Jx, Jx)
        self.g += torch.einsum("bri,br->i", Jx, r0)
        self.blocks.append((torch.einsum("bri,brj->bij", Jz, Jz),
                            torch.einsum("bri,brj->bij", Jz, Jx),
                            torch.einsum("bri,br->bi", Jz, r0)))

    def answer(self, kind: str):
        """As :func:`_answer` gives a request of ``kind``."""
        if kind == "cost":
            return self.cost, self.sims
        lin = (self.H, self.g, self.blocks)
        return (self.cost, lin, self.sims) if kind == "lin_cost" else lin


def _answer(prob: _Problem, kind: str, xs: torch.Tensor, zs):
    """What a request of :func:`_lm_steps` asks: ``lin`` the linearisation at (xs, zs),
    ``lin_cost`` it with the cost and states, ``cost`` (cost, states)."""
    if kind == "cost":
        return prob.cost_and_states(xs, zs)
    return prob.linearise(xs, zs, with_cost=kind == "lin_cost")


def _drive(steps):
    """The value of the generator ``steps`` (:func:`_lm_steps`, :meth:`OutputErrorSetting.steps`),
    its requests answered one at a time (an error raised into it)."""
    answer, error = None, None
    try:
        while True:
            request = steps.send(answer) if error is None else steps.throw(error)
            try:
                answer, error = _answer(*request), None
            except (RuntimeError, torch.linalg.LinAlgError) as err:
                answer, error = None, err
    except StopIteration as stop:
        return stop.value


def _lm_steps(prob: _Problem, xs, zs, iters: int, rtol: float,
              start: tuple[float, list] | None = None):
    """Levenberg–Marquardt from (xs, zs), as a generator of requests ``(prob, kind, xs,
    zs)`` (:func:`_answer`; :func:`_drive` answers them one by one, :func:`_drive_together`
    several fits' at once); its value (xs, zs, cost, iterations, last linearisation,
    simulated states). Stopped when a step lowers the cost by less than ``rtol`` of it or
    by less than 0.01 (the residuals are in noise units: a change far below a standard
    error). ``start``: the (cost, states) at (xs, zs) when known
    (:meth:`_Problem.cost_and_states`).

    An iteration's first trial point is simulated with its difference members at once
    (``lin_cost``): when the step is taken, as most are, that is the next iteration's
    linearisation, and the trial's cost comes with it; a retried step (larger damping) is
    simulated alone. Same steps, costs and linearisations as linearising every
    iteration's point anew."""
    c, sims = start if start is not None else (yield (prob, "cost", xs, zs))
    mu, lin, it = 1e-3, None, 0
    ahead = None  # the linearisation at the current point, when the taken step made it
    for it in range(1, iters + 1):
        H, g, blocks = lin = ahead if ahead is not None else (yield (prob, "lin", xs, zs))
        ahead = None
        taken, drop = False, 0.0
        tries = 0
        while mu < 1e12:
            dx, dzs = _lm_step(H, g, blocks, mu)
            x_try = xs + dx
            z_try = [z + dz for z, dz in zip(zs, dzs)]
            if tries == 0 and it < iters:
                c_try, lin_try, sims_try = yield (prob, "lin_cost", x_try, z_try)
            else:
                (c_try, sims_try), lin_try = (yield (prob, "cost", x_try, z_try)), None
            tries += 1
            # a step that leaves the admissible set is no step (admissibility.py)
            if c_try < c and (prob.admissible is None or prob.admissible(x_try)):
                drop = (c - c_try) / max(c, 1e-300)
                xs, zs, c, sims, taken, ahead = x_try, z_try, c_try, sims_try, True, lin_try
                mu = max(mu / 3, 1e-9)
                break
            mu *= 4
        if not taken or drop < rtol or drop * c < 0.01:
            break
    return xs, zs, c, it, lin, sims


_JOINT_MEMBERS = 4096  # members simulated together (windows × difference members), at most
# and states (members × samples, 2n each): 2²³ ≈ 270 MB of 2-DOF states, so that long
# windows (a long record refit whole) join fewer trials
_JOINT_STATES = 1 << 23


def _drive_together(setting: "OutputErrorSetting", fits: list) -> list:
    """The values of the generators ``fits`` (:meth:`OutputErrorSetting.steps`), their
    requests answered together: at each round every fit still running asks one thing, and
    those on the same windows are simulated as one batch of the union of their terms (each
    member zero on the terms not its fit's), in chunks of at most ``_JOINT_MEMBERS``
    members and ``_JOINT_STATES`` states. A simulation is cheap per member and dear per
    step at a few hundred members (the per-op cost of a right-hand side), so k small fits
    together cost little more than one. Each fit's steps, costs and decisions are those
    :func:`_drive` gives it alone, to rounding (a sum over more, zero, terms); an error in
    a joint simulation makes its requests answered alone, raising into the fit that caused
    it."""
    out: list = [None] * len(fits)
    answers = {i: (None, None) for i in range(len(fits))}
    while answers:
        asked = {}
        for i, (answer, error) in answers.items():
            try:
                asked[i] = (fits[i].send(answer) if error is None else fits[i].throw(error))
            except StopIteration as stop:
                out[i] = stop.value
        answers = {}
        groups: dict = {}
        for i, request in asked.items():
            prob = request[0]
            groups.setdefault((id(prob.batches), prob.substeps), []).append(i)
        for group in groups.values():
            chunk, members, states = [], 0, 0
            for i in group:
                prob, kind, xs, _ = asked[i]
                reps = 1 if kind == "cost" else xs.numel() + 2 * prob.n + 1
                m = reps * sum(map(len, prob.batches))
                s = reps * sum(len(b) * len(b.rel) for b in prob.batches)
                if chunk and (members + m > _JOINT_MEMBERS or states + s > _JOINT_STATES):
                    answers.update(_answer_chunk(setting, chunk, asked))
                    chunk, members, states = [], 0, 0
                chunk.append(i)
                members, states = members + m, states + s
            answers.update(_answer_chunk(setting, chunk, asked))
    return out


def _answer_chunk(setting, chunk: list[int], asked: dict) -> dict:
    """{i: (answer, error)} of the requests ``asked[i]``, i in ``chunk``: together
    (:func:`_answer_jointly`) where there are several, else (or where that fails) alone."""
    if len(chunk) > 1:
        try:
            return dict(zip(chunk, ((a, None) for a in
                                    _answer_jointly(setting, [asked[i] for i in chunk]))))
        except (RuntimeError, torch.linalg.LinAlgError):
            pass
    got = {}
    for i in chunk:
        try:
            got[i] = (_answer(*asked[i]), None)
        except (RuntimeError, torch.linalg.LinAlgError) as err:
            got[i] = (None, err)
    return got


def _answer_jointly(setting, requests: list) -> list:
    """:func:`_answer` of each request ``(prob, kind, xs, zs)`` (all on the same batches),
    simulated together with the equations of the union of their terms."""
    terms = tuple(sorted(set().union(*(prob.terms for prob, _, _, _ in requests))))
    return _simulate_requests(*setting.dynamics(terms), terms, requests)


def _simulate_requests(dyn, forces, terms: tuple, requests: list) -> list:
    """The answers (:func:`_answer`) of ``requests`` ``(prob, kind, xs, zs)`` on the same
    batches, by one simulation per batch of every request's members with the equations
    ``dyn`` (and ``forces``) of ``terms``, a superset of each request's: the coefficients
    of each put into the columns of its terms, zero elsewhere."""
    column = {k: i for i, k in enumerate(terms)}
    rows, parts = [], []
    for prob, kind, xs, _ in requests:
        if kind == "cost":
            coefs, dZ, steps = prob.coef_of(xs)[None], None, None
        else:
            coefs, dZ, steps = prob.perturbations(xs)
        full = coefs.new_zeros(coefs.shape[0], len(terms))
        full[:, torch.as_tensor([column[k] for k in prob.terms], dtype=torch.long)] = coefs
        rows.append(full)
        parts.append((coefs.shape[0], dZ, _GaussNewtonSums(xs.numel(), steps)))
    coef = torch.cat(rows)
    R = coef.shape[0]
    first = requests[0][0]
    rep = lambda v: None if v is None else v.repeat(R, *([1] * (v.dim() - 1)))
    for j, b in enumerate(first.batches):
        B = len(b)
        z0 = torch.cat([zs[j] if dZ is None else (zs[j][None] + dZ[:, None]).reshape(
            reps * B, -1) for (_, _, _, zs), (reps, dZ, _) in zip(requests, parts)])
        sim = _simulate(dyn, forces, coef, z0, b.rel, rep(b.tau), rep(b.u), rep(b.t0),
                        first.substeps)
        r = first.residuals(b, sim, R)
        start = 0
        for reps, _, sums in parts:
            stop = start + reps * B
            sums.add(r[start:stop], sim[start:stop])
            start = stop
    return [sums.answer(kind) for (_, kind, _, _), (_, _, sums) in zip(requests, parts)]


class OutputErrorSetting:
    """What every output-error fit of one data set shares: targets, noise levels,
    difference steps, horizons."""

    def __init__(self, problem, segments, measured, config, dtype,
                 progress: Callable[[str], None] | None = None):
        self.problem, self.config, self.dtype = problem, config, dtype
        # where the tests are (output_error_refit's ``progress``): a line each
        self.say = progress or (lambda line: None)
        self.segments = list(segments)
        self.use_qd = measured is not None and all(m.qd is not None for m in measured)
        self.measured = self.segments if measured is None else list(measured)
        self.sq, self.sqd = _pooled_noise(self.measured)
        n = self.n = self.segments[0].n_dof
        stack = lambda attr: np.concatenate([getattr(m, attr).reshape(-1, n)
                                             for m in self.measured])
        floor = lambda s, ref: np.maximum(s, 1e-9 * np.maximum(ref, 1e-300))
        sig = floor(self.sq, stack("q").std(axis=0))
        if self.use_qd:
            sig = np.concatenate([sig, floor(self.sqd, stack("qd").std(axis=0))])
        self.device = getattr(problem.G, "device", None)
        self.sigma = torch.as_tensor(sig, dtype=dtype, device=self.device)
        spread = np.concatenate([np.concatenate([s.q, s.qd], axis=-1).reshape(-1, 2 * n)
                                 for s in self.segments]).std(axis=0)
        self.dz = torch.as_tensor(_REL_STEP * np.maximum(spread, 1e-8), dtype=dtype,
                                  device=self.device)
        self.angles = getattr(problem.lagrangian, "angles", None)
        longest = max(float((s.t[:, -1] - s.t[:, 0]).max()) for s in self.segments)
        self.top = min(longest, config.output_error.horizon_max or longest)
        self.dt = min(float(np.median(np.diff(s.t, axis=-1))) for s in self.segments)
        self.trials: dict = {}  # trial_fit's results by (fit, drop, add)
        self._batches: dict = {}  # by horizon
        self._dynamics: dict = {}  # by terms

    def smoothed_states(self) -> list[torch.Tensor]:
        return [torch.as_tensor(np.concatenate([s.q, s.qd], axis=-1), dtype=self.dtype,
                                device=self.device)
                for s in self.segments]

    def batches(self, horizon: float) -> list[_Batch]:
        """The windows of ``horizon`` seconds in batches (made once per horizon: the fits
        on the same windows share them, and :func:`_drive_together` joins them by it)."""
        if horizon not in self._batches:
            self._batches[horizon] = [
                _Batch(i, seg, meas, w, self.use_qd, self.dtype, self.device)
                for i, (seg, meas) in enumerate(zip(self.segments, self.measured))
                for w in rollout_windows(seg, range(seg.n_trajectories), horizon, 0.0,
                                         cover_end=True)]
        return self._batches[horizon]

    def dynamics(self, terms: tuple[int, ...]):
        """(equations of motion, force library or None) of the problem's ``terms``
        (ascending: Lagrangian, Rayleigh, then force terms), made once per set (sympy)."""
        if terms not in self._dynamics:
            problem = self.problem
            m_l = len(problem.lagrangian)
            h = len(problem.rayleigh) if problem.rayleigh is not None else 0
            lag = [k for k in terms if k < m_l]
            ray = [k - m_l for k in terms if m_l <= k < m_l + h]
            frc = [k - m_l - h for k in terms if k >= m_l + h]
            dyn = TermDynamics([problem.lagrangian.exprs[k] for k in lag],
                               [problem.rayleigh.exprs[k] for k in ray],
                               problem.lagrangian.coordinates)
            self._dynamics[terms] = (dyn, problem.forces.subset(frc) if frc else None)
        return self._dynamics[terms]

    def admissible(self, support: torch.Tensor):
        """``xs ↦ bool``: the model of coefficients ``xs`` on ``support`` is admissible on
        the data (None: the problem has no constraint)."""
        adm = self.problem.admissibility
        if adm is None:
            return None
        base = torch.zeros_like(self.problem.b)

        def check(xs: torch.Tensor) -> bool:
            coef = self.problem.coefficients(base.index_put((support,), xs.to(base.dtype)))
            return adm.report(coef).admissible
        return check

    def problem_on(self, x: torch.Tensor, batches, substeps: int | None = None) -> "_Problem":
        """The output-error problem of the support ``x != 0`` on ``batches``: its equations
        of motion (:meth:`dynamics`) and the map from the support's coefficients to those
        of its terms."""
        problem = self.problem
        support = torch.nonzero(x != 0).flatten()
        terms = tuple(int(k) for k in torch.nonzero(problem.coefficients(x) != 0).flatten())
        dyn, forces = self.dynamics(terms)
        order = torch.as_tensor(terms, dtype=torch.long, device=x.device)
        base = torch.zeros_like(x)

        def coef_of(xs: torch.Tensor) -> torch.Tensor:
            return problem.coefficients(base.index_put((support,), xs))[order]
        return _Problem(dyn, forces, coef_of, batches, self.sigma, self.n, self.angles,
                        substeps or self.config.output_error.substeps, self.dz, terms)

    def run(self, x: torch.Tensor, z_est: list[torch.Tensor], horizons: Sequence[float] | None,
            iters: int | None = None, substeps: int | None = None) -> dict:
        """:meth:`steps`, its simulations run one at a time."""
        return _drive(self.steps(x, z_est, horizons, iters, substeps))

    def steps(self, x: torch.Tensor, z_est: list[torch.Tensor],
              horizons: Sequence[float] | None, iters: int | None = None,
              substeps: int | None = None):
        """Output-error fit of the support ``x != 0`` from ``x``, the windows starting from
        ``z_est`` (per segment ``(T, S, 2n)``, updated in place stage by stage); stages of
        ``horizons`` (None: doubling from ``output_error_horizon``, see the module doc);
        ``iters``: LM iterations per stage (None: ``output_error_iters``); ``substeps``: RK4
        steps per sample interval (None: ``output_error_substeps``).
        Returns {x, cost, n_res (the residuals' count), cost_start, cost_first (the first
        stage's result, on the windows of cost_start), iterations, lin, windows, s2, horizon, stages,
        first_horizon_halved?, reason?}; ``x`` None when nothing was kept. Where a first
        window does not integrate, the automatic first horizon is halved (down to
        ``_MIN_SAMPLES`` intervals) until every one does. A generator of the simulations
        it needs (:func:`_lm_steps`), the result its value: :meth:`run` answers them one
        at a time, :func:`_drive_together` several fits' at once."""
        config, n = self.config, self.n
        support = torch.nonzero(x != 0).flatten()
        horizon = min(config.output_error.horizon, self.top) if horizons is None else horizons[0]
        xs = x[support].clone()
        out: dict = {"x": None, "stages": []}
        stages = out["stages"]
        while True:
            batches = self.batches(horizon)
            if not batches:
                return {**out, "reason": "no window of two samples or more"}
            prob = self.problem_on(x, batches, substeps)
            prob.admissible = self.admissible(support)
            zs = [torch.stack([z_est[b.seg][k, i0] for k, i0, _ in b.windows]) for b in batches]
            n_res = sum(b.y.numel() for b in batches)
            try:
                c0, sims0 = yield (prob, "cost", xs, zs)
            except (RuntimeError, torch.linalg.LinAlgError) as err:
                c0, why = math.inf, f"the selected model does not integrate: {err}"
            else:
                why = "the selected model's rollouts blow up"
            if not stages:
                out["cost_start"] = c0
            if not math.isfinite(c0) and not stages and horizons is None \
                    and horizon / 2 >= _MIN_SAMPLES * self.dt:
                # a window started from a bad smoothed state (a trajectory's edge at high
                # noise) can run into a singularity (the spherical pendulum's pole) before
                # the data pull it back: shorter first windows, until every one integrates
                horizon /= 2
                out["first_horizon_halved"] = out.get("first_horizon_halved", 0) + 1
                continue
            if not math.isfinite(c0):
                if not stages:
                    out["reason"] = why
                break
            last = (horizon >= self.top - 1e-9 if horizons is None
                    else horizon == horizons[-1])
            # the shorter stages only bring the start into the optimum's basin
            xs_new, zs_new, c, it, lin, sims = yield from _lm_steps(
                prob, xs, zs, iters or config.output_error.iters, 1e-10 if last else 1e-3,
                start=(c0, sims0))
            per = c / n_res
            entry = {"horizon": horizon, "windows": sum(map(len, batches)),
                     "cost_per_sample": per, "iterations": it}
            if stages and not per <= 1.5 * stages[-1]["cost_per_sample"] + 0.5:
                stages.append({**entry, "kept": False})
                break
            stages.append({**entry, "kept": True})
            if len(stages) == 1:
                out["cost_first"] = c  # on the same windows as cost_start
            xs = xs_new
            n_par = xs.numel() + 2 * n * entry["windows"]
            full = torch.zeros_like(x).index_put((support,), xs)
            out.update({"x": full, "cost": c, "n_res": n_res, "iterations": it, "lin": lin,
                        "windows": entry["windows"], "s2": c / max(n_res - n_par, 1),
                        "horizon": horizon, "support": support})
            with torch.no_grad():
                for b, sim in zip(batches, sims):
                    for j, (k, i0, i1) in enumerate(b.windows):
                        z_est[b.seg][k, i0:i1] = sim[j]
            if last:
                break
            if horizons is None:
                # doubling, except that a last stage of nearly the whole length is not
                # worth its cost next to the whole length itself
                horizon = 2 * horizon if 2 * horizon <= self.top / 1.5 else self.top
            else:
                horizon = horizons[horizons.index(horizon) + 1]
        return out


def _rate_groups(problem: "ScaledProblem") -> list[list[int]]:
    """The excited Rayleigh terms in free-term indices, grouped by rate: the damping laws
    that can stand in for each other (viscous q̇²/2, Coulomb |q̇|, drag q̇²|q̇|/3 on the
    same rate)."""
    ray = problem.rayleigh
    if ray is None or getattr(ray, "weights", None) is None:
        return []
    m_l = len(problem.lagrangian)
    free = {k: i for i, k in enumerate(problem.free_idx)}
    w = np.asarray(ray.weights)
    groups: list[list[int]] = []
    seen: list[int] = []
    for j in range(len(ray)):
        if m_l + j not in free or any(np.array_equal(w[j], w[s]) for s in seen):
            continue
        seen.append(j)
        group = [free[m_l + r] for r in range(len(ray)) if m_l + r in free
                 and np.array_equal(w[r], w[j]) and bool(problem.excited[free[m_l + r]])]
        if group:
            groups.append(group)
    return groups


_MIN_SAMPLES = 4  # the shortest first windows, in sample intervals
_RIVAL_ITERS = 6
# a swap trial (support terms dropped, rivals added) is not run where the Gauss–Newton
# model at the fit predicts its cost to rise by more than this times the current cost
# (:func:`scores`): a swap that drops a law the data need, at low noise by 10⁵–10⁶ times
# the cost (the double pendulum at 1e-4 with q̇ measured: six swaps, each ending 2e5–6e6
# times above the current cost, 1.9 s of a 4.9 s fit). On 14 runs of the hardest
# settings (docs/robustness.md) with swaps kept, the highest prediction of any trial that
# did lower the cost was 0.69 times the current cost (a pair swap on the cart at 6e-2 on
# q, seed 9, predicted +0.54, kept at -0.10)
SWAP_SCREEN = 1.0
_SWAP_PASSES = 3
_LAGRANGIAN_PASSES = 3
_PRUNE_ITERS = 3  # removing a weak term moves the optimum little


def trial_fit(setting: "OutputErrorSetting", fitted: dict, drop: int | Sequence[int] | None,
           add: int | Sequence[int] | None) -> tuple[dict, list[torch.Tensor]]:
    """The current support with free term(s) ``drop`` removed (None: none) and term(s)
    ``add`` added (None: none), refit by output error for ``_RIVAL_ITERS`` iterations over
    the current windows from the current fit's states. The rest start from the current fit
    and each added term from the regression's coordinate step, (b_a − G_a·x) / G_aa with
    the others held there (in turn): its best stand-in for the dropped terms plus what the
    current fit leaves (a full regression refit can move the other terms to where the
    model does not integrate). Returns (run result, its window states).

    A trial is deterministic in (the current fit, drop, add): one already made from the
    same fit is taken from ``setting.trials`` (a later pass of the damping-law test
    repeats the trials of every rate whose fit has not changed since)."""
    key = _trial_key(fitted, drop, add)
    if key in setting.trials:
        got, z = setting.trials[key]
        return dict(got), [v.clone() for v in z]
    got, z = _trial_fit(setting, fitted, drop, add)
    setting.trials[key] = (dict(got), [v.clone() for v in z])
    return got, z


def _trial_key(fitted: dict, drop, add) -> tuple:
    norm = lambda v: None if v is None else (int(v),) if isinstance(v, int) else tuple(
        int(k) for k in v)
    return (fitted["x"].detach().cpu().numpy().tobytes(), float(fitted["cost"]),
            float(fitted["horizon"]), norm(drop), norm(add))


def _trial_fit(setting, fitted: dict, drop, add) -> tuple[dict, list[torch.Tensor]]:
    trial, z = _trial_start(setting, fitted, drop, add)
    return setting.run(trial, z, [fitted["horizon"]], _RIVAL_ITERS), z


def _trial_start(setting, fitted: dict, drop, add) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """(the trial's start, a copy of the fit's window states): :func:`trial_fit`."""
    G, b = setting.problem.G, setting.problem.b
    trial = fitted["x"].clone()
    if drop is not None:
        trial[torch.as_tensor(drop, dtype=torch.long)] = 0.0
    for a in ([] if add is None else [add] if isinstance(add, int) else add):
        start = float((b[a] - G[a] @ trial) / G[a, a].clamp_min(1e-300))
        trial[a] = start if start != 0.0 else 1e-12  # nonzero: in the support
    return trial, [v.clone() for v in fitted["z"]]


def trial_fits(setting: "OutputErrorSetting", fitted: dict, trials: Sequence[tuple]
               ) -> list[tuple[dict, list[torch.Tensor]]]:
    """:func:`trial_fit` of each ``(drop, add)`` of ``trials``, those not made yet run
    together (:func:`_drive_together`: their simulations in joint batches), each the
    result :func:`trial_fit` gives it alone, to rounding."""
    todo: dict = {}
    for drop, add in trials:
        key = _trial_key(fitted, drop, add)
        if key not in setting.trials:
            todo.setdefault(key, (drop, add))
    if len(todo) > 1:
        starts = [_trial_start(setting, fitted, drop, add) for drop, add in todo.values()]
        got = _drive_together(setting, [setting.steps(trial, z, [fitted["horizon"]],
                                                      _RIVAL_ITERS) for trial, z in starts])
        for key, (_, z), result in zip(todo, starts, got):
            setting.trials[key] = (dict(result), [v.clone() for v in z])
    return [trial_fit(setting, fitted, drop, add) for drop, add in trials]


def scores(setting: "OutputErrorSetting", fitted: dict, sets: Sequence[Sequence[int]],
           drops: Sequence[Sequence[int]] | None = None
           ) -> list[float] | tuple[list[float], list[float | None]]:
    """The score (Rao) statistics of adding each set of free terms to the current fit: the
    Gauss–Newton decrease of the cost (noise units), with every window state free,

        Δ_A = g_UᵀS_UU⁻¹g_U − g_PᵀS_PP⁻¹g_P,    U = P ∪ A,

    S and g the Hessian and gradient of the cost in the coefficients with the window states
    eliminated (their Schur complement), linearised once at the fit with the terms of every
    set at zero; P the fit's support. Each is the first-order cost decrease from adding A,
    and a bound on that of a trial that adds A and drops support terms (the trial's model
    is nested in the one with A added), so a trial with a score far below its margin cannot
    pass it (:func:`_best_trial` with ``output_error.screen``).

    With ``drops`` (per set, the support terms the trial drops; empty: none), also the
    cost change the same quadratic model predicts for each trial that drops some (a swap):
    its least cost over U with the dropped terms at zero, less the current cost (None for
    a trial that drops nothing). Not a bound (a swap moves far along the dropped terms),
    but where it says the cost at least doubles the trial is hopeless: see
    :data:`SWAP_SCREEN`."""
    extra = sorted({int(a) for A in sets for a in A} - set(fitted["support"].tolist()))
    x = fitted["x"].clone()
    x[torch.as_tensor(extra, dtype=torch.long)] = 1e-12  # in the model, at (nearly) zero
    support = torch.nonzero(x != 0).flatten()
    batches = setting.batches(fitted["horizon"])
    z_est = fitted["z"]
    zs = [torch.stack([z_est[b.seg][k, i0] for k, i0, _ in b.windows]) for b in batches]
    prob = setting.problem_on(x, batches)
    H, g, blocks = prob.linearise(x[support], zs)
    S, invs = _reduced(H, blocks, 0.0)
    for (_, Bm, gz), Ai in zip(blocks, invs):
        g = g - torch.einsum("bki,bkl,bl->i", Bm, Ai, gz)
    where = {int(k): i for i, k in enumerate(support.tolist())}
    base = [where[int(k)] for k in fitted["support"].tolist()]

    def decrease(idx: list[int]) -> float:
        gi = g[idx]
        try:
            return float(gi @ torch.linalg.solve(S[idx][:, idx], gi))
        except torch.linalg.LinAlgError:
            return math.inf  # no bound
    d0 = decrease(base)
    got = [decrease(base + [where[int(a)] for a in A if int(a) not in base]) - d0
           for A in sets]
    if drops is None:
        return got
    xs = x[support]

    def change(A, D) -> float | None:
        # the quadratic model's least cost with the terms D at zero and A free, less the
        # current cost: c(Δ) = c0 + 2gᵀΔ + ΔᵀSΔ over U = P ∪ A with Δ_D = −x_D fixed
        if not D:
            return None
        drop = [where[int(k)] for k in D]
        free = [i for i in base + [where[int(a)] for a in A] if i not in drop]
        d = -xs[drop]
        fixed = float(2 * g[drop] @ d + d @ S[drop][:, drop] @ d)
        b = g[free] + S[free][:, drop] @ d
        try:
            return fixed - float(b @ torch.linalg.solve(S[free][:, free], b))
        except torch.linalg.LinAlgError:
            return None
    return got, [change(A, D) for A, D in zip(sets, drops)]


def _added(add) -> list[int]:
    return [] if add is None else [add] if isinstance(add, int) else list(add)


def _best_trial(setting, fitted, trials, names, tried: list, margin: float | None = None,
                what: str = "trials"):
    """The lowest-cost (run, states, report entry) of ``trials`` [(drop, add)] (each a
    free-term index, a list of them, or None), each logged in ``tried``; None when none
    integrates. ``margin``: the decrease a trial must beat to be kept; with
    ``output_error.screen`` s, a trial whose score (:func:`scores`) is below s·margin is
    logged as skipped and not run, as is a swap whose predicted cost change (:func:`scores`)
    is above :data:`SWAP_SCREEN` times the current cost (s = 0: every trial runs, its
    score and prediction recorded). ``what`` names the test in its progress line
    (``setting.say``)."""
    best = None
    screen = setting.config.output_error.screen
    score, predicted = [None] * len(trials), [None] * len(trials)
    if margin is not None and trials:
        score, predicted = scores(setting, fitted, [_added(add) for _, add in trials],
                                  [_added(drop) for drop, _ in trials])
    skip = [sc is not None and screen > 0 and (
        sc < screen * margin or (pc is not None and pc > SWAP_SCREEN * fitted["cost"]))
        for sc, pc in zip(score, predicted)]
    todo = [t for t, s in zip(trials, skip) if not s]
    if todo:  # a test whose trials the screen all skipped takes no time: no line
        screened = len(trials) - len(todo)
        setting.say(f"output_error: {what}: {len(todo)} trial fit{'s' * (len(todo) != 1)}"
                    + (f" ({screened} screened out)" if screened else ""))
    run = iter(trial_fits(setting, fitted, todo))
    for (drop, add), sc, pc, skip in zip(trials, score, predicted, skip):
        got, z = ({"x": None}, None) if skip else next(run)
        if drop is None:
            entry = {"term": names[add]}
        elif isinstance(drop, int):
            entry = {"term": names[drop], "rival": names[add]}
        elif add is None or isinstance(add, int):
            entry = {"terms": [names[j] for j in drop],
                     "rival": names[add] if add is not None else None}
        else:
            entry = {"terms": [names[j] for j in drop], "rivals": [names[a] for a in add]}
        entry.update(cost=got.get("cost", math.inf), cost_current=fitted["cost"])
        if sc is not None:
            entry["score"] = sc
        if pc is not None:
            entry["predicted_change"] = pc
        if skip:
            entry["skipped"] = True
        tried.append(entry)
        if got["x"] is not None and (best is None or got["cost"] < best[0]["cost"]):
            best = (got, z, entry)
    return best


def _accepted(setting, best, margin: float, current: float, key: str) -> dict | None:
    """The fit of ``best`` converged (``output_error_iters``), when its cost is below the
    current one by more than ``margin``; else None."""
    if best is None or not best[0]["cost"] < current - margin:
        return None
    got, z, entry = best
    done = setting.run(got["x"], z, [got["horizon"]])
    if done["x"] is not None:
        got = done
    entry[key], entry["cost"] = True, got["cost"]
    _say_change(setting, f"{key} {_entry_change(entry)}", current, got["cost"])
    return {**got, "z": z}


def _say_change(setting, change: str, before: float, after: float) -> None:
    """The progress line of a change a test kept, with the cost before and after it."""
    setting.say(f"output_error: {change} (cost {before:.6g} -> {after:.6g})")


def _entry_change(entry: dict) -> str:
    """A trial's report entry as a change: ``term``, ``a -> b`` (a swap), or the lists."""
    old = entry.get("terms") or entry.get("term")
    new = entry.get("rivals") or entry.get("rival")
    text = lambda v: " + ".join(v) if isinstance(v, list) else str(v)
    if "terms" not in entry and "rival" not in entry:
        return text(old)  # an addition
    return f"{text(old)} -> {text(new) if new is not None else 'none'}"


def _damping_swaps(setting: OutputErrorSetting, fitted: dict, config) -> tuple[dict, list]:
    """The damping-law test: each selected Rayleigh term replaced in turn by the other
    powers of its rate (:func:`trial_fit`); a swap is kept when it lowers the cost (a negative
    log-likelihood in noise units, same number of terms) by more than
    ``output_error_swap_margin``. A rate with several laws selected is first tested against
    one law alone (:func:`_consolidated`). After a pass that kept a change the laws are
    tested again (at most ``_SWAP_PASSES`` passes): a law chosen while another rate's was
    wrong may have stood in for it."""
    names = [setting.problem.names[k] for k in setting.problem.free_idx]
    tried: list[dict] = []
    for _ in range(_SWAP_PASSES):
        swapped = False
        for group in _rate_groups(setting.problem):
            got = _consolidated(setting, fitted, group, config, names, tried)
            if got is not None:
                fitted, swapped = got, True
            for j in [k for k in group if fitted["x"][k] != 0]:
                alts = [r for r in group if fitted["x"][r] == 0]
                margin = config.output_error.swap_margin
                best = _best_trial(setting, fitted, [(j, r) for r in alts], names, tried,
                                   margin, f"damping swaps of {names[j]}")
                got = _accepted(setting, best, margin, fitted["cost"], "kept")
                if got is not None:
                    fitted, swapped = got, True
        if not swapped:
            break
    return fitted, tried


def pair_swaps(setting: OutputErrorSetting, fitted: dict, config) -> tuple[dict, list]:
    """The laws of two rates swapped at once: for every pair of rates with one law each,
    every pair of their other laws (:func:`trial_fit`), the best kept when it lowers the cost
    by more than ``output_error_swap_margin``; repeated while one is kept. Run where the
    fit still misfits after the one-law swaps (:func:`misfit`): two wrong laws can each
    make the other's swap look worse (the double pendulum at σ = 1e-1 on q, seed 2)."""
    names = [setting.problem.names[k] for k in setting.problem.free_idx]
    tried: list[dict] = []
    for _ in range(_SWAP_PASSES):
        single = [(g, [k for k in g if fitted["x"][k] != 0]) for g in _rate_groups(setting.problem)]
        single = [(g, sel[0]) for g, sel in single if len(sel) == 1]
        trials = [([j1, j2], [r1, r2])
                  for i, (g1, j1) in enumerate(single) for g2, j2 in single[i + 1:]
                  for r1 in g1 if r1 != j1 for r2 in g2 if r2 != j2]
        margin = config.output_error.swap_margin
        got = _accepted(setting, _best_trial(setting, fitted, trials, names, tried, margin,
                                             "pair swaps of the damping laws"),
                        margin, fitted["cost"], "kept")
        if got is None:
            break
        fitted = got
    return fitted, tried


def _consolidated(setting: OutputErrorSetting, fitted: dict, group: list[int], config, names,
                  tried: list) -> dict | None:
    """A rate's a ≥ 2 selected laws replaced by each other law of the rate alone
    (:func:`trial_fit`), the best kept by the criterion of the other tests (cost +
    ``output_error_prune_margin`` per term, and a swap's ``output_error_swap_margin``):
    when its cost rises by less than (a − 1) prune margins less a swap margin. None when
    not kept. Laws of one rate stand in for each other over the rates a trajectory visits:
    on the spherical pendulum's nearly constant φ̇, |φ̇| and φ̇²|φ̇|/3 (with a constant
    torque) stand in for φ̇²/2, each significant given the other, so that neither a swap
    of one nor the removal of one finds the viscous law. Removing one of the selected laws
    alone is left to the backward elimination at the end, which sees the final support
    (the spherical pendulum at 6e-2, seed 0: |φ̇| beside a constant torque on φ costs
    nothing to remove, but the law left, φ̇⁴/4, then blocks the swaps that lead to the
    viscous laws)."""
    selected = [k for k in group if fitted["x"][k] != 0]
    if len(selected) < 2:
        return None
    allowed = (config.output_error.prune_margin * (len(selected) - 1)
               - config.output_error.swap_margin)
    trials = [(selected, r) for r in group if r not in selected]
    best = _best_trial(setting, fitted, trials, names, tried,
                       what=f"one law for {' + '.join(names[k] for k in selected)}")
    return _accepted(setting, best, -allowed, fitted["cost"], "kept")


def _damping_additions(setting: OutputErrorSetting, fitted: dict, config) -> tuple[dict, list]:
    """Forward selection of damping by likelihood: on each rate with no damping law
    selected, every law of its rate is added in turn (:func:`trial_fit`); the best is kept
    when it lowers the cost by more than ``output_error_add_margin`` (one parameter more),
    and the search repeats over the rates still without one. At high noise the regression
    drops weak damping that the trajectories' likelihood still sees."""
    def bare(fitted):
        return [r for group in _rate_groups(setting.problem)
                if not any(fitted["x"][k] != 0 for k in group) for r in group]
    return _forward(setting, fitted, config.output_error.add_margin, bare, None,
                    what="damping additions")


def lagrangian_additions(setting: OutputErrorSetting, fitted: dict, config,
                         relaw=None) -> tuple[dict, list]:
    """Forward selection of Lagrangian terms by likelihood: every excited L term not in the
    support added in turn (:func:`trial_fit`), the best kept when it lowers the cost by more
    than ``output_error_add_margin``, at most ``_LAGRANGIAN_PASSES`` times. At high noise the
    regression can settle on a wrong L that no one-term removal or damping test leads back
    from (the spherical pendulum at σ = 1e-1 with q̇ measured: no cos θ, φ̇ sin²θ, φ̇ cos θ
    and sin²θ in its place, cost 1.41 per sample over whole trajectories); with cos θ added
    the cost falls by 3206 noise units (seed 3), and the pruning takes out the stand-ins.

    After each term kept, ``relaw`` (fit ↦ fit: the damping tests) runs before the next
    pass: the laws were chosen beside the L that lacked the term, and a wrong law leaves a
    misfit that further L terms would only stand in for (the spherical pendulum at 2e-2
    with q̇ measured, seed 0: with φ̇² sin²θ added, |θ̇| and φ̇²|φ̇|/3 give way to the
    viscous laws, and no second L term is worth its margin). The search stops where the
    fit no longer misfits (cost per sample at most ``output_error_add_lagrangian_misfit``)."""
    problem = setting.problem
    m_l = len(problem.lagrangian)
    gate = config.output_error.add_lagrangian_misfit

    def excluded(fitted):
        return [i for i, k in enumerate(problem.free_idx)
                if k < m_l and fitted["x"][i] == 0 and bool(problem.excited[i])]

    def after(fitted):
        fitted = fitted if relaw is None else relaw(fitted)
        return fitted, not fitted["cost"] / fitted["n_res"] > gate
    return _forward(setting, fitted, config.output_error.add_margin, excluded,
                    _LAGRANGIAN_PASSES, after, what="Lagrangian additions")


def _forward(setting: OutputErrorSetting, fitted: dict, margin: float, candidates,
             passes: int | None, after=None, what: str = "additions") -> tuple[dict, list]:
    """Greedy forward selection: the best of ``candidates(fitted)`` (free-term indices)
    added while it lowers the cost by more than ``margin`` (at most ``passes`` additions;
    None: until none does); ``after``: fit ↦ (fit, stop), applied to each fit kept;
    ``what``: the test's name in the progress lines. Returns (fit, every trial's report
    entry)."""
    names = [setting.problem.names[k] for k in setting.problem.free_idx]
    tried: list[dict] = []
    done = 0
    while passes is None or done < passes:
        best = _best_trial(setting, fitted, [(None, r) for r in candidates(fitted)], names,
                           tried, margin, what)
        got = _accepted(setting, best, margin, fitted["cost"], "kept")
        if got is None:
            break
        fitted, done = got, done + 1
        if after is not None:
            fitted, stop = after(fitted)
            if stop:
                break
    return fitted, tried


def misfit(setting: OutputErrorSetting, fitted: dict, config) -> float:
    """The fit's cost per sample (a right model's is about one), and where it is above
    ``output_error_add_lagrangian_misfit`` that of a refit (``_RIVAL_ITERS`` iterations)
    with twice the RK4 substeps: the integrator's own error can make the misfit (the double
    pendulum at σ = 1e-4 on q, seed 1, true support: 1.10 per sample, 0.87 with two
    substeps)."""
    per = fitted["cost"] / fitted["n_res"]
    if not per > config.output_error.add_lagrangian_misfit:
        return per
    return min(per, _finer_misfit(setting, fitted, fitted["horizon"], config))


def _finer_misfit(setting: OutputErrorSetting, fitted: dict, horizon: float, config) -> float:
    """Cost per sample of the fit refit (``_RIVAL_ITERS`` iterations) on windows of
    ``horizon`` with twice the RK4 substeps (inf where that refit fails)."""
    z = [v.clone() for v in fitted["z"]]
    got = setting.run(fitted["x"], z, [horizon], _RIVAL_ITERS, 2 * config.output_error.substeps)
    return got["cost"] / got["n_res"] if got["x"] is not None else math.inf


def longer_misfit(setting: OutputErrorSetting, fitted: dict, config) -> float:
    """The cost per sample on the next longer windows (twice the fit's, or whole
    trajectories), refit there (``_RIVAL_ITERS`` iterations) with twice the RK4 substeps:
    where a fit's windows could not be lengthened, whether its model stops tracking (a
    misfit above the gate) or only the integrator's error grew against a tiny noise level
    (exact data: the double pendulum's true model at σ = 0, 1.0–1.4 per sample on 1 s
    windows with one substep, its noise level estimated at 5e-6)."""
    h = fitted["horizon"]
    longer = 2 * h if 2 * h <= setting.top / 1.5 else setting.top
    return _finer_misfit(setting, fitted, longer, config)


def _kept(entries: list[dict]) -> bool:
    return any(e.get("kept") for e in entries)


def where_it_misfits(setting: OutputErrorSetting, fitted: dict, config, relaw=None
                     ) -> tuple[dict, dict]:
    """The tests that run only where the fit still misfits (:func:`misfit` above
    ``output_error_add_lagrangian_misfit``; the trials refit whole trajectories, and a
    right L leaves no misfit to explain): pair swaps of the laws (with
    ``output_error_swaps``: two wrong laws leave a misfit too, that L terms would stand in
    for), then the Lagrangian additions (``relaw``, the damping tests, after each term
    kept: :func:`lagrangian_additions`). A fit whose windows could not be
    lengthened to whole trajectories (a longer stage rejected) misfits too where its cost
    per sample on the next longer windows is above the gate (:func:`longer_misfit`), whatever
    it is on its own short windows, where each window's own initial state absorbs what the
    model lacks (the cart pendulum at 6e-2 on q with one mass anchored: an L without
    gravity, 1.0 per sample on 0.5 s windows, 24 on 2 s). Returns (fit, report entries:
    misfit, longer_misfit?, short_horizon? (where that counted), added_lagrangian,
    pair_swaps?)."""
    report: dict = {"misfit": misfit(setting, fitted, config), "added_lagrangian": []}
    gate = config.output_error.add_lagrangian_misfit
    if not report["misfit"] > gate and fitted["horizon"] < setting.top - 1e-9:
        report["longer_misfit"] = longer_misfit(setting, fitted, config)
        if report["longer_misfit"] > gate:
            report["short_horizon"] = fitted["horizon"]
    if not (report["misfit"] > gate or "short_horizon" in report):
        return fitted, report
    setting.say("output_error: the fit misfits (" + (
        f"{report['longer_misfit']:.3g} per sample on longer windows" if "short_horizon"
        in report else f"{report['misfit']:.3g} per sample") + "): the search for what it lacks")
    if config.output_error.swaps:
        fitted, report["pair_swaps"] = pair_swaps(setting, fitted, config)
        if _kept(report["pair_swaps"]):
            report["misfit"] = misfit(setting, fitted, config)
            if not (report["misfit"] > gate or "short_horizon" in report):
                return fitted, report
    fitted, report["added_lagrangian"] = lagrangian_additions(setting, fitted, config, relaw)
    return fitted, report


def _covariance(lin, s2: float) -> torch.Tensor:
    """Gauss–Newton covariance ``(p, p)`` of the scaled free coefficients: the inverse of
    the window states' Schur complement at the linearisation ``lin``, times ``s2``."""
    H, _, blocks = lin
    S, _ = _reduced(H, blocks, 0.0)
    return torch.linalg.inv(S) * s2


def _free_t(lin, xs: torch.Tensor, s2: float) -> torch.Tensor:
    """Gauss–Newton t-statistics ``(p,)`` of the scaled free coefficients ``xs``."""
    se = _covariance(lin, s2).diagonal().clamp_min(0).sqrt()
    return xs / se.clamp_min(1e-300)


def _prune(setting: OutputErrorSetting, fitted: dict, config) -> tuple[dict, list]:
    """Backward elimination by likelihood: first the terms weak alone as a group
    (:func:`_prune_group`), then the selected terms in order of their output-error
    |t|, each whose removal raises the cost (noise units) by less than
    ``output_error_prune_margin`` is dropped and the rest refit; terms with t² above four
    margins are not tried (the cost would rise by about t²), nor any after the first
    removal rejected. A removal's cost after ``_PRUNE_ITERS`` iterations bounds its optimum
    from above, so an accepted removal is never one the converged fit would reject; the
    fit is converged once at the end."""
    problem, margin = setting.problem, config.output_error.prune_margin
    names = [problem.names[k] for k in problem.free_idx]
    tried: list[dict] = []
    fitted = _prune_group(setting, fitted, margin, names, tried)
    for _ in range(int((fitted["x"] != 0).sum())):
        support = fitted["support"]
        t = _free_t(fitted["lin"], fitted["x"][support], fitted["s2"])
        removed = False
        for i in torch.argsort(t.abs()).tolist():
            if abs(float(t[i])) > 2 * math.sqrt(margin) or support.numel() <= 1:
                break
            j = int(support[i])
            trial = fitted["x"].clone()
            trial[j] = 0.0
            z = [v.clone() for v in fitted["z"]]
            got = setting.run(trial, z, [fitted["horizon"]], _PRUNE_ITERS)
            entry = {"term": names[j], "t": float(t[i]), "cost": got.get("cost", math.inf),
                     "cost_current": fitted["cost"]}
            tried.append(entry)
            if got["x"] is not None and got["cost"] < fitted["cost"] + margin:
                entry["kept_out"] = True
                _say_change(setting, f"kept out {names[j]}", fitted["cost"], got["cost"])
                fitted = {**got, "z": z}
                removed = True
            break  # the next term has a larger |t|: after a rejection, stop
        if not removed:
            break
    if any(e.get("kept_out") for e in tried):
        done = setting.run(fitted["x"], fitted["z"], [fitted["horizon"]])
        if done["x"] is not None:
            fitted = {**done, "z": fitted["z"]}
    return fitted, tried


def _prune_group(setting: OutputErrorSetting, fitted: dict, margin: float, names,
                 tried: list) -> dict:
    """All the terms that are weak alone (t² < margin) removed at once, kept out when the
    cost rises by less than ``margin`` per term: the same criterion as one at a time (cost
    + margin · terms), for terms that stand in for each other along a nearly null direction
    (the spherical pendulum's φθ̇, φ̇ sin θ, φ̇ cos θ, φ̇ sin²θ: nearly a total derivative
    over the polar angles visited), where each one's removal alone leaves the rest out of
    balance and the iterations short of the optimum."""
    support = fitted["support"]
    t = _free_t(fitted["lin"], fitted["x"][support], fitted["s2"])
    # |t| against the root: a term with no uncertainty has t ~ 1e300, whose square overflows
    order = [i for i in torch.argsort(t.abs()).tolist() if abs(float(t[i])) < math.sqrt(margin)]
    weak = [int(support[i]) for i in order]
    if len(weak) < 2 or len(weak) >= support.numel():
        return fitted
    trial = fitted["x"].clone()
    trial[weak] = 0.0
    z = [v.clone() for v in fitted["z"]]
    got = setting.run(trial, z, [fitted["horizon"]], _RIVAL_ITERS)
    entry = {"term": " + ".join(names[j] for j in weak), "terms": [names[j] for j in weak],
             "t": [float(t[i]) for i in order],
             "cost": got.get("cost", math.inf), "cost_current": fitted["cost"]}
    tried.append(entry)
    if got["x"] is not None and got["cost"] < fitted["cost"] + margin * len(weak):
        entry["kept_out"] = True
        _say_change(setting, f"kept out {entry['term']}", fitted["cost"], got["cost"])
        return {**got, "z": z}
    return fitted


def output_error_refit(problem: "ScaledProblem", x: torch.Tensor,
                       segments: Sequence[Trajectories],
                       measured: Sequence[Trajectories] | None, config: "FitConfig",
                       progress: Callable[[str], None] | None = None
                       ) -> tuple[torch.Tensor, dict]:
    """The selected fit ``x`` ``(f,)`` (scaled free terms, support ``x != 0``) refined as
    the module docstring says, and a report {applied, reason?, cost_start, cost,
    iterations, windows, horizon, stages: [{horizon, windows, cost_per_sample,
    iterations, kept}], added and added_lagrangian: [{term, cost, cost_current, kept?}],
    misfit (the cost per sample before the Lagrangian additions, which run only above
    ``output_error_add_lagrangian_misfit``; :func:`misfit`), swaps: [{term, rival, cost,
    cost_current, kept?}, or {terms, rival, ...} for a rate's laws consolidated], pair_swaps: [{terms,
    rivals, cost, cost_current, kept?}] (where the misfit starts the Lagrangian
    additions), pruned: [{term,
    t, cost, cost_current, kept_out?}], noise_q,
    noise_qd, change, std}. ``segments``: the fit's data (their smoothed q, q̇ start the
    first windows); ``measured``: the measured signals of the same trajectories (the
    targets, q̇ included where measured; None: ``segments``' q); ``progress``: called with
    a line as each likelihood test starts (its trial fits) and when one keeps a change."""
    report: dict = {"applied": False}
    if not bool((x != 0).any()):
        return x, {**report, "reason": "empty support"}
    setting = OutputErrorSetting(problem, segments, measured, config, x.dtype, progress)
    z_est = setting.smoothed_states()
    fitted = setting.run(x, z_est, None)
    report["stages"] = fitted["stages"]
    report["cost_start"] = fitted.get("cost_start")
    if "first_horizon_halved" in fitted:
        report["first_horizon_halved"] = fitted["first_horizon_halved"]
    # the later stages' costs are over fewer, longer windows: not comparable to the start's
    if fitted["x"] is None or not fitted["cost_first"] < fitted["cost_start"]:
        return x, {**report, "reason": fitted.get("reason", "no step lowered the output error")}
    fitted = {**fitted, "z": z_est}
    # the damping laws first: a wrong one leaves a misfit that L terms would stand in for
    steps = (("added", _damping_additions, config.output_error.add),
             ("swaps", _damping_swaps, config.output_error.swaps))
    report.update({key: [] for key, _, on in steps if on})

    def relaw(fitted: dict) -> dict:
        # the damping tests; again after a Lagrangian term is kept, since the laws were
        # chosen beside the L that lacked it (a law may have stood in for it, a weak one
        # been left out) and on the windows it allowed
        for key, step, on in steps:
            if on:
                fitted, again = step(setting, fitted, config)
                report[key] += again
        return fitted
    fitted = relaw(fitted)
    if config.output_error.add_lagrangian:
        fitted, more = where_it_misfits(setting, fitted, config, relaw)
        report.update(more)
    changed = any(_kept(report.get(key, []))
                  for key in ("added", "swaps", "pair_swaps", "added_lagrangian"))
    if changed and fitted["horizon"] < setting.top - 1e-9:
        # a wrong or missing law can keep the windows short (its longer stage fails to
        # track): with the new laws, the horizons are extended again
        again = setting.run(fitted["x"], fitted["z"], None)
        report["stages_after_swaps"] = again["stages"]
        if again["x"] is not None:
            longer = again["horizon"] > fitted["horizon"]
            fitted = {**again, "z": fitted["z"]}
            if longer and _kept(report.get("added_lagrangian", [])):
                fitted = relaw(fitted)
    if config.output_error.prune:
        fitted, report["pruned"] = _prune(setting, fitted, config)
    x_new = fitted["x"]
    names = problem.names
    before, after = problem.coefficients(x), problem.coefficients(x_new)
    report.update({
        "applied": True, "cost": fitted["cost"], "iterations": fitted["iterations"],
        "windows": fitted["windows"], "horizon": fitted["horizon"],
        "noise_q": np.asarray(setting.sq).tolist(),
        "noise_qd": (None if setting.sqd is None or not setting.use_qd
                     else np.asarray(setting.sqd).tolist()),
        "change": {names[k]: float(after[k] - before[k]) for k in range(len(names))
                   if after[k] != 0 or before[k] != 0},
        "std": _std(problem, fitted["support"], x_new, fitted["lin"], fitted["s2"])})
    return x_new, report


def _pooled_noise(measured: Sequence[Trajectories]):
    """Per coordinate noise levels of q and q̇ (None unmeasured), the median over segments."""
    qs, qds = zip(*(noise_std(m) for m in measured))
    qd = None if any(v is None for v in qds) else np.median(np.stack(qds), axis=0)
    return np.median(np.stack(qs), axis=0), qd


def _reduced(H, blocks, mu):
    """The Schur complement of the window states, and their damped blocks' inverses."""
    S = H + mu * torch.diag(torch.diagonal(H).clamp_min(1e-300))
    invs = []
    for A, Bm, _ in blocks:
        Ad = A + mu * torch.diag_embed(torch.diagonal(A, dim1=-2, dim2=-1).clamp_min(1e-300))
        try:
            Ai = torch.linalg.inv(Ad)
        except torch.linalg.LinAlgError:
            # a window whose residuals do not fix its whole initial state (the cart at 1e-1
            # on q, seed 2, stopped here on "linalg.inv: ... singular"): the pseudo-inverse
            # gives the undetermined directions a zero step
            Ai = torch.linalg.pinv(Ad, hermitian=True)
        S = S - torch.einsum("bki,bkl,blj->ij", Bm, Ai, Bm)
        invs.append(Ai)
    return S, invs


def _lm_step(H, g, blocks, mu):
    """Levenberg–Marquardt step (dx, [dz per batch]) of the block system."""
    S, invs = _reduced(H, blocks, mu)
    rhs = g.clone()
    for (A, Bm, gz), Ai in zip(blocks, invs):
        rhs = rhs - torch.einsum("bki,bkl,bl->i", Bm, Ai, gz)
    dx = -torch.linalg.solve(S, rhs)
    dzs = [-torch.einsum("bkl,bl->bk", Ai, gz + torch.einsum("bki,i->bk", Bm, dx))
           for (A, Bm, gz), Ai in zip(blocks, invs)]
    return dx, dzs


def _std(problem, support, x, lin, s2) -> dict[str, float]:
    """Gauss–Newton standard errors of the physical coefficients (at the last linearisation,
    the residual variance per degree of freedom ``s2``)."""
    if lin is None:
        return {}
    try:
        cov = _covariance(lin, s2)
    except torch.linalg.LinAlgError:
        return {}
    Jc = problem.coefficient_jacobian(support, x.dtype)           # (m, p)
    var = torch.einsum("mi,ij,mj->m", Jc, cov, Jc).clamp_min(0)
    coef = problem.coefficients(x)
    return {problem.names[k]: float(var[k].sqrt()) for k in range(len(problem.names))
            if coef[k] != 0}
