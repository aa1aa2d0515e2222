"""The polish of Algorithm 1's design on the closed loop's design gradient (codesign.outer.polish).

Nevistić–Primbs has V* = (x1²/2 + x2²)/ρ for every ρ, so dJ/dρ = w_p − 1/(2ρ²) in closed form.
A "network" with the exact ∂ₓV at one design but a wrong ρ-dependence stands in for an
Algorithm 1 run whose ∂V̂/∂ρ is off: the closed-loop gradient must not inherit that error.
"""

import dataclasses
import numpy as np
import pytest

from codesign.errors import UsageError
from codesign.hjb.base import HJBSolution, JointTrainingSolver, TorchValueFunction
from codesign.loading import load_problem
from codesign.outer import Polish
from codesign.outer.polish import _gradients, _newton_step, _secant, polish_states, polished
from codesign.outer.result import CoDesignResult
from codesign.integrators import Budget
from codesign.selfcheck import SelfCheck
from codesign.vocabulary import InnerStatus, RunStatus


class WrongInRho(TorchValueFunction):
    """(x1²/2 + x2²)/ρ0 · (ρ0/ρ)^k: exact in x at ρ = ρ0 for every k, ∂_ρ exact only for k = 1."""

    def __init__(self, rho0, k):
        self.rho0, self.k, self.rho = float(rho0), float(k), np.array([float(rho0)])

    def torch_value(self, rho, x):
        return (0.5 * x[:, 0] ** 2 + x[:, 1] ** 2) / self.rho0 * (self.rho0 / rho[..., 0]) ** self.k

    def _np(self, X):
        import torch
        return torch.as_tensor(np.atleast_2d(np.asarray(X, float)))

    def value(self, X):
        import torch
        return self.torch_value(torch.as_tensor(self.rho), self._np(X)).numpy()

    def gradient(self, X):
        X = np.atleast_2d(X)
        return np.stack([X[:, 0], 2 * X[:, 1]], 1) / self.rho0 * (self.rho0 / self.rho[0]) ** self.k

    def hessian(self, X):
        return np.broadcast_to(np.diag([1.0, 2.0]) / self.rho0, (len(np.atleast_2d(X)), 2, 2)).copy()

    def to_dict(self):
        return {"kind": "test"}


def _exact_dJ(pb, rho):
    return pb.w_p - pb.w_c / (2 * rho ** 2)


@pytest.fixture(scope="module")
def nevistic():
    return load_problem("nevistic_primbs")[0]


@pytest.mark.parametrize("k", [1.0, 0.3])
def test_the_closed_loop_gradient_is_exact_whatever_the_networks_rho_derivative(nevistic, k):
    """At ρ = 1.8 (away from ρ* = √5, dJ/dρ = −0.054): the closed loop's dJ/dρ within 1e-4 of
    the closed form (the integrator's rtol, 1e-4, is the error: measured 2.6e-5) for the exact V
    (k = 1) and for one whose ∂V/∂ρ is 70% off (k = 0.3), where the network's own gradient is
    off by 0.1."""
    pb, rho = nevistic, 1.8
    vf = WrongInRho(rho, k)
    X0, w0 = polish_states(pb, SelfCheck())  # the 8 × 8 Gauss rule of ω
    g_sim, g_net, H, _, se = _gradients(pb, vf, np.array([rho]), X0, w0, 200.0, Polish(), Budget(None))
    exact = _exact_dJ(pb, rho)
    assert g_sim[0] == pytest.approx(exact, abs=1e-4)
    if k != 1.0:
        assert abs(g_net[0] - exact) > 0.05
    # the network's curvature: w_c k(k+1)/(2ρ³) (its ∫ωV = (ρ0/ρ)^k/(2ρ0))
    assert H[0, 0] == pytest.approx(pb.w_c * k * (k + 1) / (2 * rho ** 3), rel=1e-6)


def test_a_newton_step_stays_in_the_bounds_and_the_trust_region():
    g, H = np.array([-1.0, 2.0, 0.5]), np.diag([1.0, 1.0, -4.0])
    rho, lo, hi = np.array([1.0, 1.0, 1.0]), np.array([0.0, 0.5, 0.0]), np.array([10.0, 10.0, 10.0])
    step = _newton_step(g, H, rho, lo, hi, np.array([2.0, 2.0, 0.05]))
    # unconstrained: +1; at the bound 0.5: −0.5 (not −2); the concave direction gets |H| = 4 and the trust radius
    np.testing.assert_allclose(step, [1.0, -0.5, -0.05], atol=1e-8)


def test_a_steep_coordinate_does_not_shorten_a_flat_ones_step():
    # the secants' diagonal model on the plant: k_B flat (∂J/∂k_B = 0.59, secant 0.02), d_B steep
    g, H = np.array([0.59, -11.2]), np.diag([0.02, 6300.0])
    rho, lo, hi = np.array([10.86, 0.278]), np.array([10.0, 0.1]), np.array([20.0, 1.0])
    step = _newton_step(g, H, rho, lo, hi, np.array([0.54, 0.014]))
    np.testing.assert_allclose(step, [-0.54, 11.2 / 6300.0], rtol=1e-12)  # k_B: the trust radius
    # and one in the full (network Hessian) model keeps the shared eigenvalue floor
    full = _newton_step(g, np.array([[0.02, 0.1], [0.1, 6300.0]]), rho, lo, hi, np.array([0.54, 0.014]))
    assert -0.54 <= full[0] < -0.05 and abs(full[1]) <= 0.014


def test_the_closed_loops_gradients_give_a_flat_direction_its_curvature():
    """The network sees no curvature along ρ_2 (the plant's base stiffness); a step of 1 there
    that changed the closed loop's gradient by 2 sets it to 2, the other direction kept."""
    H = _secant(np.diag([1.0, 0.0]), np.array([0.0, 1.0]), np.array([0.0, 2.0]))
    np.testing.assert_allclose(H, np.diag([1.0, 2.0]), atol=1e-12)
    # a gradient change against the step leaves that curvature as it was; a steep coordinate
    # (secant 1000) does not raise a flat one's (secant 0.5)
    np.testing.assert_array_equal(_secant(np.eye(2), np.array([1.0, 0.0]), np.array([-1.0, 0.0])), np.eye(2))
    H = _secant(np.eye(2), np.array([-0.45, -0.006]), np.array([-0.225, -6.0]))
    np.testing.assert_allclose(np.diag(H), [0.5, 1000.0])


class OffInRho(TorchValueFunction):
    """V*(ρ, x)·(1 + c(ρ − ρ*)): exact at ρ* = √5, its ∂V/∂ρ there off by c·V* (c = 0.05: the
    network's own dJ/dρ at ρ* is +0.011 instead of 0, its optimum about 0.3 above ρ*)."""

    def __init__(self, rho, c=0.05):
        self.rho, self.c = np.atleast_1d(np.asarray(rho, float)), c

    def _factor(self, rho):
        return 1 + self.c * (rho - np.sqrt(5.0))

    def torch_value(self, rho, x):
        return (0.5 * x[:, 0] ** 2 + x[:, 1] ** 2) / rho[..., 0] * self._factor(rho[..., 0])

    def value(self, X):
        X = np.atleast_2d(X)
        return (0.5 * X[:, 0] ** 2 + X[:, 1] ** 2) / self.rho[0] * self._factor(self.rho[0])

    def gradient(self, X):
        X = np.atleast_2d(X)
        return np.stack([X[:, 0], 2 * X[:, 1]], 1) / self.rho[0] * self._factor(self.rho[0])

    def hessian(self, X):
        f = self._factor(self.rho[0]) / self.rho[0]
        return np.broadcast_to(np.diag([1.0, 2.0]) * f, (len(np.atleast_2d(X)), 2, 2)).copy()

    def to_dict(self):
        return {"kind": "test"}


class _Trained(JointTrainingSolver):
    """A joint-training solver stand-in whose trained value is :class:`OffInRho`."""

    name = "test"

    def train_jointly(self, problem, rho0, checkpoint=None, resume=False):  # pragma: no cover - not used
        raise NotImplementedError

    def solve(self, problem, rho, warm_start=None):  # pragma: no cover - not used
        raise NotImplementedError

    def check_applicable(self, problem):  # pragma: no cover - not used
        pass

    def solution_at(self, solution, rho):
        import torch
        moved = OffInRho(rho, solution.value_function.c)
        X, w = solution.problem.omega_points()
        r = torch.tensor(np.asarray(rho, float), requires_grad=True)
        I = (torch.as_tensor(w) * moved.torch_value(r, torch.as_tensor(X))).sum()
        (g,) = torch.autograd.grad(I, [r])
        return HJBSolution(problem=solution.problem, rho=np.asarray(rho, float), integral_V=float(I.detach()),
                           grad_integral_V=g.numpy(), value_function=moved, residual=0.0,
                           status=InnerStatus.TRAINED, message="moved", solver=self.name)


def test_polish_brings_a_design_with_a_wrong_rho_derivative_to_the_closed_form_optimum(nevistic):
    """Algorithm 1 "stopped" at ρ = 2.0 with a value whose ∂V/∂ρ is off; the polish ends within
    1e-3 of ρ* = √5 (the closed loop's gradient vanishes there, the network's does not), and
    the result records every step."""
    pb = nevistic
    start = HJBSolution(problem=pb, rho=np.array([2.0]), integral_V=0.0, grad_integral_V=np.zeros(1),
                        value_function=OffInRho(2.0), residual=0.0, status=InnerStatus.TRAINED, message="", solver="test")
    sol = _Trained().solution_at(start, [2.0])
    result = CoDesignResult(rho=np.array([2.0]), fun=pb.objective([2.0], sol.integral_V), integral_V=sol.integral_V,
                            design_cost=2.0, jac=np.zeros(1), success=True, status=RunStatus.SUCCESS, message="trained",
                            nit=1, nfev=1, strategy="simultaneous", solver="test", solution=sol)
    out = polished(pb, _Trained(), result, Polish(steps=6), SelfCheck())
    assert out.rho[0] == pytest.approx(np.sqrt(5.0), abs=1e-3)
    rec = out.extra["polish"]
    assert rec["applied"] and rec["rho_trained"] == [2.0] and len(rec["steps"]) >= 3
    assert rec["steps"][0]["step"][0] == pytest.approx(0.1)  # the trust region: 5% of ρ
    assert "polished on the closed loop's design gradient" in out.message and out.solution.value_function.rho[0] == out.rho[0]


def test_the_polish_is_skipped_where_it_does_not_apply():
    """A deterministic exit-time problem: neither the regulator's polish nor the stochastic one."""
    pb = dataclasses.replace(load_problem("noisy_quartic")[0], diffusion=None)
    assert not pb.is_stochastic and not pb.is_regulator
    result = CoDesignResult(rho=pb.rho0, fun=1.0, integral_V=1.0, design_cost=0.0, jac=np.zeros(pb.l), success=True,
                            status=RunStatus.SUCCESS, message="", nit=1, nfev=1, strategy="simultaneous", solver="test",
                            solution=HJBSolution(problem=pb, rho=pb.rho0, integral_V=1.0, grad_integral_V=np.zeros(pb.l),
                                                 value_function=WrongInRho(1.0, 1.0), residual=0.0,
                                                 status=InnerStatus.TRAINED, message="", solver="test"))
    out = polished(pb, _Trained(), result, Polish(), SelfCheck())
    assert out.rho is result.rho and out.extra["polish"] == {
        "applied": False, "reason": "the polish integrates deterministic regulators only"}


@pytest.mark.parametrize("bad", [{"steps": -1}, {"trust": 0}, {"xtol": float("nan")}, {"max_seconds": -1}])
def test_bad_polish_settings_are_refused(bad):
    with pytest.raises(UsageError, match="polish"):
        Polish(**bad)


class ExactPlusSpread(TorchValueFunction):
    """mixed_quartic's V* = W(Qx)/ρ plus (ρ − ρ_a)·a(|x|² − n/3): exact in x at ρ_a, and a ∂V/∂ρ
    off by a(|x|² − n/3), whose mean over ω is zero and whose spread the states must average out."""

    def __init__(self, Q, rho_a, a, rho=None):
        import torch
        self.Q, self.rho_a, self.a = torch.as_tensor(Q), float(rho_a), float(a)
        self.rho = np.array([float(rho_a if rho is None else rho)])

    def torch_value(self, rho, x):
        z = x @ self.Q.T
        h = self.a * ((x * x).sum(1) - x.shape[1] / 3)
        return (z * z / 2 + z ** 4 / 4).sum(1) / rho[..., 0] + (rho[..., 0] - self.rho_a) * h

    def value(self, X):
        import torch
        return self.torch_value(torch.as_tensor(self.rho), torch.as_tensor(np.atleast_2d(X))).numpy()

    def gradient(self, X):
        import torch
        return self.torch_gradient(torch.as_tensor(self.rho), torch.as_tensor(np.atleast_2d(X))).numpy()

    def hessian(self, X):  # pragma: no cover - not used by the polish
        raise NotImplementedError

    def to_dict(self):
        return {"kind": "test"}


def test_sampled_states_are_raised_until_the_design_is_known_to_the_precision():
    """mixed_quartic in 5 states (its polish starts at samples of ω) from 3% above ρ*, with a
    value exact in x at ρ* whose ∂V/∂ρ is off by a zero-mean a(|x|² − 5/3), a = 0.04: its 64
    states leave a standard error that would move ρ by about 0.25%, so near ρ* they are raised
    to what ``precision`` = 2e-3 asks (about 450), and the design ends within 3e-3 of the closed
    form (about three standard errors), with two standard errors within the curvature times the
    precision."""
    from codesign.outer.polish import _newton_steps
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "problems" / "mixed_quartic.py"
    spec = importlib.util.spec_from_file_location("mixed_quartic_module", path)
    mq = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mq)
    pb = load_problem("mixed_quartic", {"d": "5"})[0]
    rho_star = mq.optimum(5)[0]
    vf = ExactPlusSpread(mq.mixing_matrix(5), rho_star, 0.04)
    polish = Polish(steps=8)
    rho, steps, note, states, _ = _newton_steps(pb, vf, np.array([1.03 * rho_star]), polish, SelfCheck())
    assert steps[0]["states"] == 64 and states > 300, (steps, states)
    assert rho[0] == pytest.approx(rho_star, rel=3e-3), steps
    last = steps[-1]
    curvature = 2 * pb.w_p / rho_star  # J = w_p ρ + C/ρ, C = w_p ρ*²
    assert 2 * last["standard_error"][0] <= 1.2 * curvature * polish.precision * rho_star
    assert note == "converged"


def test_the_standard_error_and_the_states_it_asks_for():
    """Equal weights: the standard error is the sample's standard deviation over √N; the states
    stay while the gradient is beyond two standard errors, else (spread/target)² within the
    bounds, with target = |c|·precision·scale/2."""
    from codesign.outer.polish_states import standard_error, states_needed

    c = np.random.default_rng(3).normal(size=(400, 2)) * [1.0, 3.0]
    w = np.full(400, 1 / 400)
    np.testing.assert_allclose(standard_error(c, w), c.std(0, ddof=1) / 20, rtol=1e-12)
    se = np.array([0.01, 0.02])
    assert states_needed([0.05, -0.05], se, [2.0, 2.0], [1.0, 1.0], 1e-3, 64, 1024) == 64
    # the second component is within 2 se: spread 0.16 (0.02·√64) against 0.5·2·1e-3 = 1e-3
    assert states_needed([0.05, 0.01], se, [2.0, 2.0], [1.0, 1.0], 1e-3, 64, 10 ** 6) == round((0.16 / 1e-3) ** 2)
    assert states_needed([0.05, 0.01], se, [2.0, 2.0], [1.0, 1.0], 1e-3, 64, 1024) == 1024
