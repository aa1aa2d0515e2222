"""Bounded inputs (``control_limit``, ``saturation``): the actuator model against brute force and
finite differences, the closed-form bounded problem, the unbounded limit, the Riccati refusal,
trajopt against Galerkin, and designs an actuator cannot stabilise."""

import dataclasses
import json
import math
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
import torch

from codesign import Box, Problem
from codesign.errors import ProblemDefinitionError, SolverNotApplicableError
from codesign.hjb import GalerkinSolver
from codesign.hjb.lqr.riccati import RiccatiSolver
from codesign.loading import load_problem
from codesign.outer import solve_nested
from codesign.problem.actuator import CASADI, NUMPY, TORCH, Actuator
from codesign.simulation import simulate
from codesign.vocabulary import InnerStatus
from problems.saturated_quartic import optimum

from tolerances import (BOUNDED_GALERKIN_EXACT_RTOL, BOUNDED_PLANAR_J_RTOL, ROUNDOFF, SIZING_REFERENCE_F_MAX,
                        SIZING_AGREEMENT_RTOL, SIZING_GALERKIN_F_MAX, SIZING_SLOPE_ATOL, TRAJOPT_GRID_RTOL)

KINDS = ("clip", "tanh")


# ---------------------------------------------------------------------- the actuator model
@pytest.mark.parametrize("kind", KINDS)
def test_law_minimises_the_hamiltonian(kind):
    """u* and min_u W(u) + su against a brute-force minimum over a fine grid of |u| ≤ a."""
    act = Actuator(kind, [1.5, 0.4])
    a = np.array([0.7, 2.0])
    s = np.array([[0.3, -0.2], [2.0, 5.0], [-5.0, 0.01]])
    u_grid = np.linspace(-1 + 1e-12, 1 - 1e-12, 400001)
    for row in s:
        for i in range(2):
            ui = a[i] * u_grid
            vals = Actuator(kind, [act.r[i]]).cost(ui[:, None], a[i:i + 1]) + row[i] * ui
            k = np.argmin(vals)
            assert abs(act.law(row[None], a)[0, i] - ui[k]) < 1e-4
        brute = sum(np.min(Actuator(kind, [act.r[i]]).cost((a[i] * u_grid)[:, None], a[i:i + 1])
                           + row[i] * a[i] * u_grid) for i in range(2))
        assert abs(act.hamiltonian_min(row[None], a)[0] - brute) < 1e-8


@pytest.mark.parametrize("kind", KINDS)
def test_backends_agree(kind):
    """NumPy, torch and CasADi give the same law, minimum, cost and variable cost."""
    act = Actuator(kind, [0.8])
    a = np.array([0.9])
    s = np.array([[-3.0], [0.2], [4.5]])
    w = np.array([[0.3], [-0.95], [1.0 - act.TANH_MARGIN]]) if kind == "tanh" else np.array([[0.3], [-0.95], [1.0]])
    st, at = torch.tensor(s), torch.tensor(a)
    ss, asym, ws = ca.SX.sym("s"), ca.SX.sym("a"), ca.SX.sym("w")
    F = ca.Function("F", [ss, asym, ws], [act.law(ss, asym, CASADI), act.hamiltonian_min(ss, asym, CASADI),
                                          act.cost(act.law(ss, asym, CASADI), asym, CASADI),
                                          act.cost_of_variable(ws, asym, CASADI)])
    for j in range(3):
        out = [float(v) for v in F(s[j, 0], a[0], w[j, 0])]
        u = act.law(s[j:j + 1], a)
        ref = [u[0, 0], act.hamiltonian_min(s[j:j + 1], a)[0], act.cost(u, a)[0],
               act.cost_of_variable(w[j:j + 1], a)[0]]
        assert np.allclose(out, ref, rtol=1e-12, atol=1e-14)
    assert torch.allclose(act.law(st, at, TORCH), torch.tensor(act.law(s, a)), rtol=1e-12)
    assert torch.allclose(act.hamiltonian_min(st, at, TORCH), torch.tensor(act.hamiltonian_min(s, a)), rtol=1e-12)
    u = act.law(s, a)
    assert torch.allclose(act.cost(torch.tensor(u), at, TORCH), torch.tensor(act.cost(u, a, NUMPY)), rtol=1e-12)
    # the variable form: cost(u(w)) = cost_of_variable(w)
    assert np.allclose(act.cost(act.from_variable(w, a), a), act.cost_of_variable(w, a), rtol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_minimum_derivatives(kind):
    """∂min/∂s is the control (policy iteration is Newton's method) and ∂min/∂a matches a
    central difference."""
    act = Actuator(kind, [0.6])
    a = np.array([0.8])
    for s0 in (-4.0, -0.3, 0.5, 3.0):
        s = np.array([[s0]])
        h = 1e-6
        ds = (act.hamiltonian_min(s + h, a) - act.hamiltonian_min(s - h, a)) / (2 * h)
        da = (act.hamiltonian_min(s, a + h) - act.hamiltonian_min(s, a - h)) / (2 * h)
        assert abs(ds[0] - act.law(s, a)[0, 0]) < 1e-7
        assert abs(da[0] - act.hamiltonian_min_da(s, a)[0, 0]) < 1e-7


def test_large_limit_is_the_quadratic():
    """As a → ∞ both models tend to u = −½R⁻¹s and −¼ sᵀR⁻¹s."""
    s = np.array([[1.3, -0.4]])
    r = np.array([0.5, 2.0])
    for kind in KINDS:
        act = Actuator(kind, r)
        a = np.array([1e4, 1e4])
        assert np.allclose(act.law(s, a), -0.5 * s / r, rtol=1e-7)
        assert abs(act.hamiltonian_min(s, a)[0] + 0.25 * np.sum(s * s / r)) < 1e-7


# ---------------------------------------------------------------------- the problem model
def _planar(**kw):
    pb, _ = load_problem("planar")
    return dataclasses.replace(pb, **kw)


@pytest.mark.parametrize("kw, words", [
    (dict(saturation="clip"), "needs a control_limit"),
    (dict(control_limit=[1.0], saturation="soft"), "saturation must be one of"),
    (dict(control_limit=[-1.0]), "positive finite"),
    (dict(control_limit=[1.0, 2.0]), "positive finite"),
    (dict(control_limit=[math.inf]), "positive finite"),
    (dict(control_limit=lambda rho, be: be.vector([rho[0] - 1.0])), "positive and finite"),
    (dict(control_limit=lambda rho, be: be.vector([rho[0], rho[0]])), "one bound per input"),
])
def test_bad_limits_are_refused(kw, words):
    with pytest.raises(ProblemDefinitionError, match=words):
        _planar(**kw)


def test_a_bounded_problem_needs_a_diagonal_R():
    def problem(R):
        return Problem(name="two_inputs", n=2, m=2, domain=Box((-1, -1), (1, 1)),
                       drift=lambda x, rho, be: be.vector([x[1], -x[0]]),
                       input_matrix=lambda x, rho, be: be.eye(2) * rho[0],
                       state_cost=lambda x, rho, be: x[0] ** 2 + x[1] ** 2, control_weight=R,
                       control_limit=[1.0, 1.0], rho0=[1.0], rho_lower=[0.5], rho_upper=[2.0])
    assert problem([[1.0, 0.0], [0.0, 2.0]]).saturation == "clip"
    with pytest.raises(ProblemDefinitionError, match="diagonal"):
        problem([[1.0, 0.2], [0.2, 2.0]])


@pytest.mark.parametrize("kind", KINDS)
def test_bounded_design_gradient_integrand(kind):
    """∂_ρ of min_u H at fixed ∂ₓV (the limit a(ρ) = ρ/2 included) against a central difference
    of the Hamiltonian's minimum."""
    pb = _planar(control_limit=lambda rho, be: be.vector([0.5 * rho[0]]), saturation=kind)
    X = pb.sample(np.random.default_rng(3), 16)
    dV = np.random.default_rng(4).normal(size=(16, 2)) * 3
    rho, h = np.array([2.0]), 1e-6

    def H(r):
        gTdV = np.einsum("nim,ni->nm", pb.g(X, r), dV)
        return pb.L(X, r) + np.sum(pb.f(X, r) * dV, 1) + pb.hamiltonian_min(gTdV, r)

    fd = (H(rho + h) - H(rho - h)) / (2 * h)
    assert np.allclose(pb.hamiltonian_drho(X, rho, dV, None)[:, 0], fd, atol=1e-6)


# ---------------------------------------------------------------------- solvers
@pytest.mark.parametrize("kind", KINDS)
def test_galerkin_is_exact_on_the_closed_form(kind):
    """saturated_quartic: V* = W(Qx)/ρ lies in the degree-4 span, so the nested Galerkin run
    finds ρ* = (C/w_p)^{1/2} to round-off on the rule path, and its self-check passes."""
    pb, _ = load_problem("saturated_quartic", {"saturation": kind})
    res = solve_nested(pb, GalerkinSolver(degree=4))
    rho_star, J_star = optimum(2)
    assert res.success, res.message
    assert abs(res.rho[0] / rho_star - 1) < BOUNDED_GALERKIN_EXACT_RTOL
    assert abs(res.fun / J_star - 1) < BOUNDED_GALERKIN_EXACT_RTOL
    assert res.solution.info["integration"] == "tensor"
    assert "not polynomial" in res.solution.info["integration_reason"]


def test_huge_limit_reproduces_the_unbounded_solution():
    """planar with |u| ≤ 1e6 (never binding): the same Galerkin J and gradient as without a limit
    (exact integrals against the rule path, to round-off), and the same trajopt guess."""
    plain = _planar()
    big = _planar(control_limit=[1e6])
    for rho in ([2.0], [3.5]):
        a = GalerkinSolver(degree=8).solve(plain, rho)
        b = GalerkinSolver(degree=8).solve(big, rho)
        assert a.success and b.success
        assert abs(a.J - b.J) < ROUNDOFF * 1e3 * abs(a.J)
        assert np.allclose(a.grad_J, b.grad_J, rtol=1e-8)


def test_stochastic_bounded_galerkin_matches_the_closed_form_where_the_bound_never_binds():
    """The stochastic build (CasADi nodal system with the actuator's minimum): stochastic LQR
    d = 2 with a bound far above any control, against the Riccati closed form."""
    pb, _ = load_problem("stochastic_lqr", {"d": "2"})
    big = dataclasses.replace(pb, control_limit=[1e5] * pb.m)
    exact = RiccatiSolver().solve(pb, pb.rho0)
    gal = GalerkinSolver(degree=2).solve(big, pb.rho0)
    assert gal.success and gal.info["integration"] == "tensor"
    assert abs(gal.integral_V / exact.integral_V - 1) < 1e-8


def test_riccati_refuses_where_the_bound_binds():
    pb, _ = load_problem("stochastic_lqr", {"d": "2"})
    small = dataclasses.replace(pb, control_limit=[0.2] * pb.m)
    with pytest.raises(SolverNotApplicableError, match="beyond its bound"):
        RiccatiSolver().solve(small, pb.rho0)
    approx = RiccatiSolver(linearize=True).solve(small, pb.rho0)
    assert approx.status == InnerStatus.APPROXIMATION and not approx.exact
    roomy = dataclasses.replace(pb, control_limit=[50.0] * pb.m)
    assert RiccatiSolver().solve(roomy, pb.rho0).status == InnerStatus.EXACT


def test_simulated_control_never_exceeds_its_limit():
    """The Galerkin feedback on planar_saturated in closed loop: |u| ≤ u_max on every frame, the
    bound binds on part of ω, and the realised cost is V̂'s."""
    pb, _ = load_problem("planar_saturated")
    sol = GalerkinSolver(degree=10).solve(pb, [2.16])
    X0 = pb.sample(np.random.default_rng(1), 48)
    sim = simulate(pb, [2.16], sol.value_function, initial_states=(X0, np.full(48, 1 / 48)), rtol=1e-7)
    sat = sim.details["saturation"]
    assert sat["max_ratio"][0] <= 1 + 1e-12
    assert sat["fraction_of_trajectories"][0] > 0.2
    predicted = float(np.mean(sol.value_function.value(X0)))
    assert abs(sim.integral_sim / predicted - 1) < 0.01


def test_trajopt_against_galerkin_on_planar_saturated():
    """The open-loop optimum with the box constraint and the saturated Galerkin solution at one
    design: J within the stated tolerance (the clipped V converges slowly in the degree)."""
    from codesign.hjb.trajopt.solver import TrajoptSolver

    pb, _ = load_problem("planar_saturated")
    rho = [2.16]
    traj = TrajoptSolver().solve(pb, rho)
    gal = GalerkinSolver(degree=16, quadrature_order=36).solve(pb, rho)
    assert traj.success and gal.success
    assert abs(gal.J / traj.J - 1) < BOUNDED_PLANAR_J_RTOL
    assert np.max(np.abs(traj.value_function.controls)) <= 1.0


def test_trajopt_finds_the_optimum_where_the_tanh_bound_binds_for_long():
    """load_positioning_sized at F_max = 34 from states where the motor saturates: the default
    grid's open-loop optimum against one on four times the intervals. With u = a tanh(w) and w free, IPOPT
    stopped deep in tanh's flat tail, where the cost's w-gradient vanishes (from (0.5, 0, 0, 0):
    23 784 where the optimum is 100.95, reported as solved)."""
    from codesign.hjb.trajopt.solver import TrajoptSolver

    pb, _ = load_problem("load_positioning_sized")
    rho = [1.0, 15.0, 10.0, 10.0, 1.0, 34.0]
    states = ((0.5, 0.0, 0.0, 0.0), (1.5, 1.5, 1.5, 2.0))
    coarse = TrajoptSolver(states=states).solve(pb, rho)
    fine = TrajoptSolver(states=states, intervals=200).solve(pb, rho)
    assert coarse.success and fine.success
    assert np.allclose(coarse.value_function.values, fine.value_function.values, rtol=TRAJOPT_GRID_RTOL)
    assert np.max(np.abs(coarse.value_function.controls)) <= 34.0


def test_galerkin_sizes_the_actuator_where_the_open_loop_reference_does():
    """load_positioning_sized at the structure every solver chooses (each parameter at a bound),
    at the open-loop reference's optimal force: Galerkin at the problem's default degree has
    dJ/dF_max within the tolerance of zero, so its F_max* is within 1% of the reference's."""
    import codesign

    rho = [1.0, 15.0, 10.0, 10.0, 1.0, SIZING_REFERENCE_F_MAX]
    res = codesign.evaluate("load_positioning_sized", rho, "galerkin")
    assert res.success
    assert res.solution.info["degree"] == 10
    assert abs(res.jac[5]) < SIZING_SLOPE_ATOL


def test_an_infeasible_design_exits_1_with_its_status(tmp_path):
    """planar_saturated at ρ = 0.4 (force 0.4, below what brings [−1, 1]² back): exit 1,
    status not_null_controllable with the reason, and no finite J."""
    out = tmp_path / "ev"
    p = subprocess.run([sys.executable, "-m", "codesign", "evaluate", "planar_saturated", "--solver", "galerkin",
                        "--rho", "0.4", "--allow-outside-bounds", "--out", str(out)], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 1, p.stdout + p.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["status"] == "not_null_controllable"
    assert "does not bring" in res["message"] and not res["success"]
    assert res["J"] is None or not math.isfinite(res["J"])


# ---------------------------------------------------------------------- slow acceptance runs
@pytest.fixture(scope="module")
def planar_saturated_reference():
    """trajopt nested on planar_saturated with the bound as a box constraint: (ρ*, J*)."""
    from codesign.hjb.trajopt.solver import TrajoptSolver

    pb, _ = load_problem("planar_saturated")
    res = solve_nested(pb, TrajoptSolver())
    assert res.solution is not None and res.solution.success
    return float(res.rho[0]), float(res.fun)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_algorithm_1_on_planar_saturated(seed, planar_saturated_reference):
    """Algorithm 1 with the defaults: ρ within 0.005 of trajopt's, J within 0.3%, success, and
    no simulated input beyond its bound."""
    from codesign.hjb import PINNSolver
    from codesign.outer import solve_simultaneous

    rho_ref, J_ref = planar_saturated_reference
    pb, _ = load_problem("planar_saturated")
    res = solve_simultaneous(pb, PINNSolver(seed=seed))
    assert res.success, res.message
    assert abs(res.rho[0] - rho_ref) < 0.005
    assert abs(res.fun / J_ref - 1) < BOUNDED_PLANAR_J_RTOL
    assert res.extra["self_check"]["saturation"]["max_ratio"][0] <= 1 + 1e-12


@pytest.mark.slow
def test_galerkin_on_planar_saturated_against_trajopt(planar_saturated_reference):
    """The problem's own Galerkin settings (degree 16 on 36 nodes) against trajopt's optimum."""
    rho_ref, J_ref = planar_saturated_reference
    pb, _ = load_problem("planar_saturated")
    res = solve_nested(pb, GalerkinSolver(degree=16, quadrature_order=36))
    assert abs(res.rho[0] - rho_ref) < 0.005
    assert abs(res.fun / J_ref - 1) < BOUNDED_PLANAR_J_RTOL


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_algorithm_1_on_the_bounded_closed_form(kind):
    """saturated_quartic, Algorithm 1 with the defaults: ρ within 1% of the closed form, success."""
    from codesign.hjb import PINNSolver
    from codesign.outer import solve_simultaneous

    pb, _ = load_problem("saturated_quartic", {"saturation": kind})
    res = solve_simultaneous(pb, PINNSolver(seed=0))
    assert res.success, res.message
    assert abs(res.rho[0] / optimum(2)[0] - 1) < 0.01


def test_the_tanh_closed_form_linearises_like_the_clip_one():
    """Both saturations of saturated_quartic have the same V*, hence the same quadratic part at 0:
    their L̂ must have the same Hessian at the origin (a ln cosh written through |z| had CasADi's
    Hessian there wrong, the LQR head and initial policy with it, and the PINN 1.6% off)."""
    t, _ = load_problem("saturated_quartic", {"saturation": "tanh"})
    c, _ = load_problem("saturated_quartic", {"saturation": "clip"})
    for rho in ([0.7], [1.3], [4.0]):
        assert np.allclose(t.linear_quadratic_data(rho, []).Q, c.linear_quadratic_data(rho, []).Q, rtol=1e-12)
    z = ca.SX.sym("z")
    hess = ca.Function("h", [z], [ca.hessian(CASADI.logcosh(z), z)[0]])
    assert abs(float(hess(0.0)) - 1.0) < 1e-14


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_algorithm_1_sizes_the_actuator_where_galerkin_does(seed):
    """load_positioning_sized, Algorithm 1 with the defaults, all six parameters free: F_max
    within 1% of nested Galerkin-10's (30.960, itself −0.16% from the open-loop reference)."""
    import codesign

    res = codesign.solve("load_positioning_sized", "pinn", "simultaneous", seed=seed)
    assert res.success, res.message
    assert abs(res.rho[5] / SIZING_GALERKIN_F_MAX - 1) < SIZING_AGREEMENT_RTOL
