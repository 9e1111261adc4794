"""TV-regularised differentiation and Kalman/RTS smoothing against independent oracles:
signals with known derivatives (sines, polynomials), raw finite differences, the textbook
Kalman recursions, least-squares polynomial fits; shapes, validation and configs."""
import time
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from lsindy_torch.data.trajectories import Trajectories
from lsindy_torch.differentiation import (DIFFERENTIATORS, KalmanRTS, SavitzkyGolay, TotalVariation,
                                          estimate_derivatives)
from lsindy_torch.differentiation.kalman import Smoother, kalman_smooth, rts_smooth
from lsindy_torch.differentiation.tv import estimate_noise_std, tv_derivative

CONF = Path(__file__).resolve().parents[1] / "conf" / "derivative"
EDGE = 5   # samples left out at each end when comparing (one-sided information there)


def signal(t):
    """Two channels, a two-tone sine and a cubic, with exact first and second derivatives."""
    x = np.stack([np.sin(2 * t) + 0.3 * np.cos(5 * t), 0.2 * t ** 3 - t ** 2 + t], axis=1)
    dx = np.stack([2 * np.cos(2 * t) - 1.5 * np.sin(5 * t), 0.6 * t ** 2 - 2 * t + 1], axis=1)
    ddx = np.stack([-4 * np.sin(2 * t) - 7.5 * np.cos(5 * t), 1.2 * t - 2], axis=1)
    return x, dx, ddx


def rel(est, exact):
    """Per-channel RMS error over the interior, relative to the RMS of the exact signal."""
    e, x = est[EDGE:-EDGE], exact[EDGE:-EDGE]
    return np.sqrt(np.mean((e - x) ** 2, axis=0) / np.mean(x ** 2, axis=0))


UNIFORM = np.arange(250) / 50.0


def jittered(seed=3):
    """250 strictly increasing, non-uniform stamps: steps 0.02 s ± 40 %."""
    rng = np.random.default_rng(seed)
    return np.concatenate([[0.0], np.cumsum(0.02 * (1 + 0.4 * rng.uniform(-1, 1, 249)))])


METHODS = {
    "tv1": TotalVariation(order=1),
    "tv2": TotalVariation(order=2),
    "kalman_jerk": KalmanRTS(model="jerk"),
    "kalman_acc": KalmanRTS(model="acceleration"),
}
# Noise-free: bounds on the relative interior RMS errors of (x, ẋ, ẍ).
EXACT_TOL = {"tv1": (1e-4, 5e-3, 0.1), "tv2": (1e-4, 2e-3, 1.5e-2),
             "kalman_jerk": (1e-8, 1e-6, 1e-5), "kalman_acc": (1e-8, 1e-6, 2e-5)}
# σ = 1e-2: bounds on the relative errors of (ẋ, ẍ), and on their ratios to the errors of
# raw central differences (np.gradient, once and twice: 0.19–0.22 and 2.6–3.1 here).
# TV of order 1 has a staircase u, whose slope is a row of spikes: its ẍ is poor.
NOISY_TOL = {"tv1": (0.15, 2.0), "tv2": (0.07, 0.45), "kalman_jerk": (0.03, 0.1),
             "kalman_acc": (0.04, 0.2)}
VS_FD = {"tv1": (0.6, 0.7), "tv2": (0.3, 0.15), "kalman_jerk": (0.15, 0.05),
         "kalman_acc": (0.2, 0.08)}


@pytest.mark.parametrize("t", [UNIFORM, jittered()], ids=["uniform", "non-uniform"])
@pytest.mark.parametrize("name", METHODS)
def test_noise_free_accuracy(name, t):
    x, dx, ddx = signal(t)
    xs, d1, d2 = METHODS[name].smooth_and_differentiate(t, x)
    for est, exact, tol in zip((xs, d1, d2), (x, dx, ddx), EXACT_TOL[name]):
        assert np.all(rel(est, exact) < tol), (name, rel(est, exact), tol)


@pytest.mark.parametrize("t", [UNIFORM, jittered()], ids=["uniform", "non-uniform"])
@pytest.mark.parametrize("name", METHODS)
def test_noisy_beats_finite_differences(name, t):
    x, dx, ddx = signal(t)
    noisy = x + 1e-2 * np.random.default_rng(0).standard_normal(x.shape)
    xs, d1, d2 = METHODS[name].smooth_and_differentiate(t, noisy)
    fd1 = np.gradient(noisy, t, axis=0)
    fd2 = np.gradient(fd1, t, axis=0)
    tol1, tol2 = NOISY_TOL[name]
    assert np.all(rel(d1, dx) < tol1), (name, rel(d1, dx))
    assert np.all(rel(d2, ddx) < tol2), (name, rel(d2, ddx))
    f1, f2 = VS_FD[name]
    assert np.all(rel(d1, dx) < f1 * rel(fd1, dx))
    assert np.all(rel(d2, ddx) < f2 * rel(fd2, ddx))
    assert np.all(rel(xs, x) < rel(noisy, x))                 # smoothing removes noise


def test_kalman_is_best_on_smooth_signals():
    """The ordering the comparison in docs/derivatives.md shows, on a clean oracle."""
    x, dx, _ = signal(UNIFORM)
    noisy = x + 1e-2 * np.random.default_rng(1).standard_normal(x.shape)
    errs = {n: rel(m.smooth_and_differentiate(UNIFORM, noisy)[1], dx)[0]
            for n, m in METHODS.items()}
    assert errs["kalman_jerk"] < errs["tv2"] < errs["tv1"]


# ----------------------------------------------------------------------------------------
# TV: the optimisation problem itself


@pytest.mark.parametrize("t", [UNIFORM, jittered()], ids=["uniform", "non-uniform"])
def test_tv_large_alpha_limits_are_polynomial_least_squares(t):
    """α → ∞ forces TV_p(u) = 0: u constant (p = 1) or linear (p = 2), so c + A u is the
    least-squares line / parabola through the data (trapezoid integration is exact there).
    The smoothed |·| (ε) leaves an O(ε/α) gap: 1e-1 at α = 1e2, ≤ 3e-4 at α = 1e6."""
    x, _, _ = signal(t)
    noisy = x[:, :1] + 0.05 * np.random.default_rng(2).standard_normal((t.size, 1))
    for order in (1, 2):
        coef = np.polyfit(t, noisy[:, 0], order)
        for alpha, tol in ((1e4, 3e-2), (1e6, 1e-3)):
            y, u = tv_derivative(t, noisy, order=order, alpha=alpha, n_iter=30)
            np.testing.assert_allclose(y[:, 0], np.polyval(coef, t), atol=tol)
            np.testing.assert_allclose(u[:, 0], np.polyval(np.polyder(coef), t), atol=tol)


def test_tv_residual_grows_with_alpha_and_given_alpha_is_used():
    x, _, _ = signal(UNIFORM)
    noisy = x + 1e-2 * np.random.default_rng(0).standard_normal(x.shape)
    res = []
    for a in (1e-6, 1e-4, 1e-2, 1.0):
        y, _, used = tv_derivative(UNIFORM, noisy, alpha=a, return_alpha=True)
        np.testing.assert_allclose(used, a)
        res.append(np.sqrt(np.mean((y - noisy) ** 2, axis=0)))
    assert np.all(np.diff(np.array(res), axis=0) > 0)


def test_tv_discrepancy_rule_matches_the_noise_level():
    x, dx, _ = signal(UNIFORM)
    noisy = x + 2e-2 * np.random.default_rng(4).standard_normal(x.shape)
    y, u = tv_derivative(UNIFORM, noisy, rule="discrepancy")
    sigma = estimate_noise_std(UNIFORM, noisy)
    np.testing.assert_allclose(np.sqrt(np.mean((y - noisy) ** 2, axis=0)), sigma, rtol=0.05)
    assert np.all(rel(u, dx) < 0.1)


@pytest.mark.parametrize("t", [UNIFORM, jittered()], ids=["uniform", "non-uniform"])
def test_noise_estimate(t):
    x, _, _ = signal(t)
    for sigma in (1e-3, 1e-2, 1e-1):
        noisy = x + sigma * np.random.default_rng(5).standard_normal(x.shape)
        np.testing.assert_allclose(estimate_noise_std(t, noisy), sigma, rtol=0.2)
    assert np.all(estimate_noise_std(t, x) < 1e-3)


def test_tv_second_pass_option():
    x, _, ddx = signal(UNIFORM)
    noisy = x + 1e-2 * np.random.default_rng(0).standard_normal(x.shape)
    _, _, d2 = TotalVariation(second="tv").smooth_and_differentiate(UNIFORM, noisy)
    assert d2.shape == x.shape and np.all(np.isfinite(d2))
    assert np.all(rel(d2, ddx) < 0.5)


# ----------------------------------------------------------------------------------------
# Kalman: banded solver and likelihood against the recursions


@pytest.mark.parametrize("model,d", [("jerk", 4), ("acceleration", 3)])
@pytest.mark.parametrize("t", [UNIFORM, jittered()], ids=["uniform", "non-uniform"])
def test_kalman_banded_equals_rts_recursions(model, d, t):
    x, _, _ = signal(t)
    noisy = x + 1e-2 * np.random.default_rng(6).standard_normal(x.shape)
    q, r = np.array([30.0, 5.0]) * (10 if d == 4 else 1), 1e-4
    (xs, d1, d2), _ = kalman_smooth(t, noisy, model, q=q, r=r, solver="banded")
    # A prior of variance 1e4 on z_0 (scaled time) is diffuse enough for O(1) signals, and
    # small enough for the covariance recursions to stay accurate (1e8 loses digits).
    z, _ = rts_smooth(t, noisy, q, r, d=d, p0=1e4)
    for k, est in enumerate((xs, d1, d2)):
        scale = np.max(np.abs(z[:, :, k]), axis=0)
        np.testing.assert_allclose(est / scale, z[:, :, k] / scale, atol=1e-6)
    (xs2, _, _), _ = kalman_smooth(t, noisy, model, q=q, r=r, solver="rts")
    np.testing.assert_allclose(xs2, xs, atol=1e-6)


@pytest.mark.parametrize("d", [3, 4])
def test_kalman_likelihood_matches_innovations(d):
    """The banded diffuse likelihood is the Kalman filter's prediction-error likelihood with
    a prior N(0, p0 I) on z_0, less its divergent ½ d log p0."""
    t = jittered()
    x, _, _ = signal(t)
    noisy = x[:, 0] + 0.05 * np.random.default_rng(7).standard_normal(t.size)
    xn = (noisy - noisy.mean()) / noisy.std()
    sm = Smoother(t, d)
    lam = 10.0 ** np.arange(-7.0, 3.0)
    R = 0.3
    quad, logdet, _ = sm.evaluate(np.repeat(xn[None], lam.size, 0), lam)
    ours = sm.nll(quad, logdet, R)
    p0 = 1e6
    kf = np.array([rts_smooth(t, xn[:, None], l * R / sm.h ** (2 * d - 1), R, d=d, p0=p0)[1][0]
                   for l in lam]) - 0.5 * d * np.log(p0)
    np.testing.assert_allclose(ours, kf, rtol=1e-5, atol=1e-3)


def test_kalman_heavy_smoothing_tends_to_polynomial_fit():
    """λ → 0: no process noise, so the smoothed signal is the least-squares polynomial of
    degree d − 1 (the augmented system stays well posed where the normal equations fail;
    λ must be ≪ S^−(2d−1) for the whole trajectory to be one polynomial)."""
    t = UNIFORM
    x, _, _ = signal(t)
    noisy = x[:, 0] + 0.05 * np.random.default_rng(8).standard_normal(t.size)
    for d in (3, 4):
        sm = Smoother(t, d)
        _, _, m = sm.evaluate(noisy[None], np.array([1e-26]), mean=True)
        coef = np.polyfit(t, noisy, d - 1)
        np.testing.assert_allclose(m[0, :, 0], np.polyval(coef, t), atol=1e-9)
        np.testing.assert_allclose(m[0, :, 1] / sm.h, np.polyval(np.polyder(coef), t),
                                   atol=1e-8)


def test_kalman_ml_recovers_the_noise_variance():
    x, _, _ = signal(UNIFORM)
    for sigma in (1e-2, 1e-1):
        noisy = x + sigma * np.random.default_rng(9).standard_normal(x.shape)
        _, params = kalman_smooth(UNIFORM, noisy)
        np.testing.assert_allclose(np.sqrt(params["r"]), sigma, rtol=0.15)


def test_kalman_given_noise_parameters():
    x, _, _ = signal(UNIFORM)
    noisy = x + 1e-2 * np.random.default_rng(0).standard_normal(x.shape)
    _, ml = kalman_smooth(UNIFORM, noisy)
    _, p = kalman_smooth(UNIFORM, noisy, r=1e-4)
    np.testing.assert_allclose(p["r"], 1e-4)
    _, p = kalman_smooth(UNIFORM, noisy, q=ml["q"][0])
    np.testing.assert_allclose(p["q"], ml["q"][0])
    np.testing.assert_allclose(p["r"][0], ml["r"][0], rtol=0.05)  # same ML optimum
    (a, _, _), p = kalman_smooth(UNIFORM, noisy, q=1.0, r=1e-4)
    np.testing.assert_allclose(p["q"], 1.0)


# ----------------------------------------------------------------------------------------
# Interface: shapes, validation, registry, config


@pytest.mark.parametrize("name", METHODS)
def test_shapes(name):
    x, _, _ = signal(UNIFORM)
    out = METHODS[name].smooth_and_differentiate(UNIFORM, x)
    assert [o.shape for o in out] == [x.shape] * 3
    out1 = METHODS[name].smooth_and_differentiate(UNIFORM, x[:, 0])
    assert [o.shape for o in out1] == [(UNIFORM.size,)] * 3
    np.testing.assert_allclose(out1[1], out[1][:, 0], rtol=1e-6, atol=1e-8)


def test_estimate_derivatives_on_trajectories():
    t = UNIFORM
    x, _, _ = signal(t)
    data = Trajectories(t=t, q=np.stack([x, 2 * x]))
    for m in METHODS.values():
        out = estimate_derivatives(data, m)
        assert out.qd.shape == out.qdd.shape == (2, t.size, 2)


@pytest.mark.parametrize("make,field", [
    (lambda: TotalVariation(order=3), "derivative.order"),
    (lambda: TotalVariation(alpha=-1.0), "derivative.alpha"),
    (lambda: TotalVariation(alpha="big"), "derivative.alpha"),
    (lambda: TotalVariation(rule="lcurve"), "derivative.rule"),
    (lambda: TotalVariation(second="spline"), "derivative.second"),
    (lambda: TotalVariation(discrepancy=0.0), "derivative.discrepancy"),
    (lambda: TotalVariation(eps=-1.0), "derivative.eps"),
    (lambda: TotalVariation(n_iter=0), "derivative.n_iter"),
    (lambda: KalmanRTS(model="snap"), "derivative.model"),
    (lambda: KalmanRTS(q=-1.0), "derivative.q"),
    (lambda: KalmanRTS(r=0.0), "derivative.r"),
    (lambda: KalmanRTS(solver="ukf"), "derivative.solver"),
])
def test_bad_arguments_name_the_field(make, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make()


@pytest.mark.parametrize("name", METHODS)
def test_bad_signals(name):
    m = METHODS[name]
    with pytest.raises(ValueError, match="at least"):
        m.smooth_and_differentiate(UNIFORM[:5], np.zeros((5, 2)))
    with pytest.raises(ValueError, match="same S"):
        m.smooth_and_differentiate(UNIFORM, np.zeros((100, 2)))
    with pytest.raises(ValueError, match="increasing"):
        m.smooth_and_differentiate(UNIFORM[::-1], np.zeros((250, 2)))
    with pytest.raises(ValueError, match="finite"):
        m.smooth_and_differentiate(UNIFORM, np.full((250, 2), np.nan))


@pytest.mark.parametrize("name,cls", [("tv", TotalVariation), ("kalman", KalmanRTS)])
def test_config_constructs_the_class(name, cls):
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / f"{name}.yaml"))
    key = cfg.pop("name")
    assert key == name and DIFFERENTIATORS[key] is cls
    assert cfg.pop("smooth") is True      # the pipeline's key, not the constructor's
    obj = DIFFERENTIATORS[key](**cfg)
    for k, v in cfg.items():
        assert getattr(obj, k) == v


def test_speed_smoke():
    """A 250-sample, 2-channel trajectory takes tens of ms (loose bound: shared CPUs)."""
    x, _, _ = signal(UNIFORM)
    noisy = x + 1e-2 * np.random.default_rng(0).standard_normal(x.shape)
    for m in (TotalVariation(), KalmanRTS()):
        m.smooth_and_differentiate(UNIFORM, noisy)
        t0 = time.perf_counter()
        for _ in range(3):
            m.smooth_and_differentiate(UNIFORM, noisy)
        assert (time.perf_counter() - t0) / 3 < 0.5


def _exhaustive_gcv_window(x: np.ndarray, order: int = 3) -> int:
    """The GCV window search before the grid (every odd window up to S/4): the reference."""
    from scipy.signal import savgol_filter
    best, best_score = None, np.inf
    for w in range(order + 3 + (order + 3 + 1) % 2, max(order + 3, x.shape[0] // 4) + 1, 2):
        smooth = savgol_filter(x, w, order, axis=0, mode="interp")
        h0 = savgol_filter(np.eye(w)[w // 2], w, order, mode="interp")[w // 2]
        score = float(np.mean((x - smooth) ** 2)) / (1.0 - h0) ** 2
        if score < best_score:
            best, best_score = w, score
    return best


@pytest.mark.parametrize("S, rate, sigma, f", [
    (500, 50, 1e-2, 0.05), (1200, 50, 5e-2, 0.05), (3000, 200, 5e-2, 0.05),
    (3000, 200, 1e-4, 0.3), (6000, 1000, 1e-2, 0.05), (6000, 1000, 5e-2, 0.05)])
def test_savgol_window_grid_finds_the_exhaustive_minimum(S, rate, sigma, f):
    """Above 401 samples the GCV search scores a geometric grid and refines around its
    near-best points (long records: hours -> seconds); it picks the window the exhaustive
    scan picks, long windows (the FFT smoothing) included."""
    from scipy.signal import savgol_filter

    from lsindy_torch.differentiation.savgol import smooth_interp
    t = np.arange(S) / rate
    rng = np.random.default_rng(2)
    x = (np.sin(2 * np.pi * f * t) + 0.3 * np.sin(2 * np.pi * 2.3 * f * t + 1))[:, None]
    x = x + sigma * rng.standard_normal(x.shape)
    assert SavitzkyGolay().window_for(x) == _exhaustive_gcv_window(x)
    for w in [w for w in (65, 301, 701) if 2 * w <= S]:
        np.testing.assert_allclose(smooth_interp(x, w, 3),
                                   savgol_filter(x, w, 3, axis=0, mode="interp"), atol=1e-12)


@pytest.mark.parametrize("S, window, order", [(250, 7, 3), (250, 63, 3), (250, 65, 2),
                                              (2000, 301, 4), (250, 249, 3)])
def test_savgol_derivatives_are_scipys_savgol_filter(S, window, order):
    """smooth_and_differentiate's filter (direct or FFT convolution inside, one product per
    end) gives scipy's ``savgol_filter(..., deriv=d, delta=dt, mode="interp")`` to rounding
    for d = 0, 1, 2, on several signals at once."""
    from scipy.signal import savgol_filter

    from lsindy_torch.differentiation.savgol import smooth_interp
    dt = 0.02
    x = np.cumsum(np.random.default_rng(3).standard_normal((S, 3)), axis=0)
    # scipy's savgol_coeffs fits raw powers of the sample offsets (150⁴ beside 1 for a
    # 301-sample quartic window): its weights are off by up to 7e-9 relative there, ours
    # are the exact ones to 3e-15 (test_savgol_weights_are_the_exact_least_squares_weights)
    tol = 1e-7 if (window, order) == (301, 4) else 1e-10
    for d in (0, 1, 2):
        ref = savgol_filter(x, window, order, deriv=d, delta=dt, axis=0, mode="interp")
        got = smooth_interp(x, window, order, d, dt)
        np.testing.assert_allclose(got, ref, rtol=0, atol=tol * np.abs(ref).max())


@pytest.mark.parametrize("window, order, deriv", [(7, 3, 1), (65, 2, 0), (301, 4, 2)])
def test_savgol_weights_are_the_exact_least_squares_weights(window, order, deriv):
    """The central weights of the filter: the deriv-th derivative at the window's centre
    of the least-squares polynomial, from the normal equations in exact rational
    arithmetic (the oracle) and from the filter in float64."""
    from fractions import Fraction

    import sympy as sp

    from lsindy_torch.differentiation.savgol import smooth_interp
    m = window // 2
    A = sp.Matrix([[Fraction(i - m) ** c for c in range(order + 1)] for i in range(window)])
    coef = (A.T * A).LUsolve(A.T)  # (order + 1, window): the fit's coefficients per sample
    exact = np.array([float(sp.factorial(deriv) * coef[deriv, j]) for j in range(window)])
    # the filter's response to a unit impulse at the centre sample of a window-long signal
    # reads the weight of every offset: out[m] = Σ_j w_j x_j
    got = np.array([smooth_interp(np.eye(window)[j], window, order, deriv)[m]
                    for j in range(window)])
    np.testing.assert_allclose(got, exact, rtol=0, atol=1e-13 * np.abs(exact).max())
