"""The outer loop: the Callback adapter, nested and simultaneous IPOPT, against references."""

import json

import casadi as ca
import numpy as np
import pytest
import scipy.optimize as so

from codesign.hjb import RiccatiSolver
from codesign.loading import load_problem
from codesign.outer import InnerSolveCallback, solve_nested, solve_simultaneous
from conftest import k_closed_form
from tolerances import FD_GRADIENT_RTOL, J_STAR, RHO_STAR

# Published optima (p = q = γ = 1).
SLQR_OPTIMA = {(5, 2.0): (0.97324755131957, 2.76549088673297), (10, 4.0): (3.08770998709517, 6.76289922497045)}
PLANAR_LQR = (2.4234330425, 5.4926202356)


def _closed_form_optimum(d, R):
    """Independent check of the published numbers: minimise |ρ| + k(ρ) dR²/(d+2) by Brent."""
    J = lambda r: r + k_closed_form(r) * d * R**2 / (d + 2)  # noqa: E731
    r = so.minimize_scalar(J, bounds=(0.5, 10.0), method="bounded", options={"xatol": 1e-12})
    return r.x, r.fun


@pytest.mark.parametrize("d,R", sorted(SLQR_OPTIMA))
def test_published_optima_agree_with_the_closed_form(d, R):
    rho, J = _closed_form_optimum(d, R)
    assert abs(rho - SLQR_OPTIMA[d, R][0]) < 1e-7 and abs(J - SLQR_OPTIMA[d, R][1]) < 1e-12


@pytest.mark.parametrize("strategy", [solve_nested, solve_simultaneous])
@pytest.mark.parametrize("d,R", sorted(SLQR_OPTIMA))
def test_stochastic_lqr_optimum(strategy, d, R):
    pb = load_problem("stochastic_lqr", {"d": str(d), "R": str(R)})[0]
    res = strategy(pb, RiccatiSolver())
    rho_star, J_star = SLQR_OPTIMA[d, R]
    assert res.success, res.message
    assert abs(res.rho[0] - rho_star) < RHO_STAR
    assert abs(res.fun - J_star) < J_STAR
    assert res.solution.exact and res.wall_time > 0 and res.nit > 0 and res.history


@pytest.mark.parametrize("strategy", [solve_nested, solve_simultaneous])
def test_planar_linearisation_baseline(strategy, planar):
    res = strategy(planar, RiccatiSolver(linearize=True))
    # a baseline, not the answer: the optimiser converges, and the self-check
    # finds that its feedback realises 24% less than its quadratic V predicts on this plant
    assert not res.success and res.status == "unverified"
    assert res.extra["self_check"]["relative_difference"] < -0.1
    assert abs(res.rho[0] - PLANAR_LQR[0]) < 1e-6
    assert abs(res.fun - PLANAR_LQR[1]) < 1e-8
    assert not res.solution.exact


@pytest.mark.parametrize("strategy", [solve_nested, solve_simultaneous])
def test_vector_design_optimum_against_dense_grid(strategy, msd):
    res = strategy(msd, RiccatiSolver())
    assert res.success
    # independent check 1: a dense grid around the optimum, refined once
    solver = RiccatiSolver()
    J = lambda k, b: solver.solve(msd, [k, b]).J  # noqa: E731
    ks, bs = np.linspace(0.3, 1.2, 31), np.linspace(0.3, 1.2, 31)
    grid = np.array([[J(k, b) for b in bs] for k in ks])
    i, j = np.unravel_index(np.argmin(grid), grid.shape)
    assert abs(res.rho[0] - ks[i]) <= 0.03 and abs(res.rho[1] - bs[j]) <= 0.03
    assert res.fun <= grid.min() + 1e-12
    # independent check 2: the gradient vanishes there by central differences
    h = 1e-5
    fd = [(J(res.rho[0] + h, res.rho[1]) - J(res.rho[0] - h, res.rho[1])) / (2 * h),
          (J(res.rho[0], res.rho[1] + h) - J(res.rho[0], res.rho[1] - h)) / (2 * h)]
    assert np.max(np.abs(fd)) < 1e-7


def test_callback_value_and_jacobian_match_finite_differences(msd):
    cb = InnerSolveCallback(msd, RiccatiSolver())
    rho = ca.MX.sym("rho", 2)
    F = ca.Function("F", [rho], [cb(rho), ca.jacobian(cb(rho), rho)])
    r0 = np.array([0.9, 1.4])
    val, jac = (np.asarray(v) for v in F(r0))
    assert abs(val.item() - RiccatiSolver().solve(msd, r0).integral_V) < 1e-14
    h = 1e-5
    fd = [(F(r0 + h * e)[0] - F(r0 - h * e)[0]).full().item() / (2 * h) for e in np.eye(2)]
    np.testing.assert_allclose(jac.ravel(), fd, rtol=FD_GRADIENT_RTOL)
    # cached: the value and the Jacobian at r0 cost one inner solve
    before = cb.nsolves
    F(r0)
    assert cb.nsolves == before


def test_callback_returns_nan_on_inner_failure_and_ipopt_recovers():
    """A design where the Riccati solve fails gives NaN, which IPOPT backtracks from."""
    from codesign import Problem
    und = load_problem("mass_spring_damper", {"damping": "0.0"})[0]
    fields = {f: getattr(und, f) for f in und.__dataclass_fields__}
    fields.update(rho_lower=[0.01, -1.0], rho0=[1.0, 0.0])
    pb = Problem(**fields)
    cb = InnerSolveCallback(pb, RiccatiSolver())
    assert np.isnan(float(cb(np.array([1.0, 0.0]))))
    res = solve_nested(pb, RiccatiSolver(), rho0=[1.0, 0.5])
    ref = solve_nested(load_problem("mass_spring_damper", {"damping": "0.0"})[0], RiccatiSolver())
    assert res.success and abs(res.fun - ref.fun) < 1e-8


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_a_signal_while_a_solve_is_journalled_waits_until_it_is_on_disk(msd, tmp_path, signame):
    """Ctrl-C, or SIGTERM as the CLI handles it, sent while a solve's model is being saved
    interrupts only after its record is written."""
    import os
    import signal

    sig = getattr(signal, signame)

    class Journalled(RiccatiSolver):
        def fingerprint(self, problem, rho0):
            return {"solver": "riccati"}

        def save_journalled(self, sol, folder):
            os.kill(os.getpid(), sig)  # the signal arrives in the middle of the journal write
            folder.mkdir(parents=True)
            (folder / "model.txt").write_text("P")

    def as_interrupt(signum, frame):  # what the CLI installs for SIGTERM
        raise KeyboardInterrupt

    before = signal.signal(signal.SIGTERM, as_interrupt)
    try:
        cb = InnerSolveCallback(msd, Journalled(), journal=tmp_path)
        with pytest.raises(KeyboardInterrupt):
            cb.solution_at(np.array([0.9, 1.4]))
    finally:
        signal.signal(signal.SIGTERM, before)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    index = json.loads((tmp_path / "solves.json").read_text())
    assert [r["model"] for r in index["solves"]] == ["0000"]
    assert (tmp_path / "0000" / "model.txt").read_text() == "P"
    expect = RiccatiSolver().solve(msd, np.array([0.9, 1.4])).integral_V
    assert float.fromhex(index["solves"][0]["integral_V_hex"]) == expect


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_an_algebraic_simultaneous_solve_stops_at_an_interrupt(monkeypatch, sig):
    """Ctrl-C or SIGTERM while IPOPT runs (a trajopt simultaneous solve went on to
    the end and said success): the signal, raised here at IPOPT's third iteration, stops the
    NLP at that iteration, and the result says interrupted, not success, with no J."""
    import os
    import signal

    from codesign.hjb import GalerkinSolver
    from codesign.outer.callback import SignalStop
    from codesign.vocabulary import RunStatus

    planar = load_problem("planar")[0]
    calls = []
    original = SignalStop.eval

    def eval_and_signal(self, arg):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), getattr(signal, sig))
        return original(self, arg)

    monkeypatch.setattr(SignalStop, "eval", eval_and_signal)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    r = solve_simultaneous(planar, GalerkinSolver(degree=4), check=None)
    assert r.status == RunStatus.INTERRUPTED and not r.success and "interrupted after" in r.message
    assert len(calls) == 3 and r.nit <= 3 and np.isnan(r.fun)
    assert planar.rho_lower[0] <= r.rho[0] <= planar.rho_upper[0]
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before  # handlers restored
    uninterrupted = solve_simultaneous(planar, GalerkinSolver(degree=4), check=None)
    assert uninterrupted.success and uninterrupted.nit > 3


@pytest.mark.slow  # about 25 s; the algebraic and journalled interrupt tests stay
def test_a_trajopt_run_stops_at_an_interrupt_in_its_start_solve(monkeypatch):
    """The trajopt simultaneous NLP starts from an inner solve at ρ0, an IPOPT run of its own
    (a signal there waited for it to finish): a SIGINT at that solve's second
    iteration stops it, and the co-design result says interrupted at ρ0, without a J."""
    import os
    import signal

    from codesign.hjb import TrajoptSolver
    from codesign.interrupts import SignalStop
    from codesign.vocabulary import RunStatus

    planar = load_problem("planar")[0]
    calls = []
    original = SignalStop.eval

    def eval_and_signal(self, arg):
        calls.append(1)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, arg)

    monkeypatch.setattr(SignalStop, "eval", eval_and_signal)
    r = solve_simultaneous(planar, TrajoptSolver(), check=None)
    assert r.status == RunStatus.INTERRUPTED and np.isnan(r.fun) and r.nit == 0 and len(calls) == 2
    np.testing.assert_array_equal(r.rho, planar.rho0)
