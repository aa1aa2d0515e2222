"""The open-loop baseline: direct trajectory optimisation from sampled initial states.

This is the classic simultaneous co-design formulation that the paper argues against
(its §I): instead of the value function, V(ρ, x0) is replaced by the optimal cost of an
open-loop trajectory from each initial state x0 of a fixed set drawn from ω,

    V_ol(ρ, x0) = min_u  Σ_s w_s [ ∫₀ᵀ e^{−γt} (L̂(x_s) + uᵀRu) dt + e^{−γT} (x_s(T)ᵀ P x_s(T) + c) ],

over a horizon T with the LQR terminal cost of the linearisation at the origin
(P(ρ, φ) the stabilising solution of the discounted Riccati equation, c = tr(σσᵀP)/γ).
The scenarios s share one control u(t) per initial state: the uncertain parameters φ at
Gauss nodes (weights w_s) and, for stochastic problems, fixed Brownian increments
(sample average, Euler–Maruyama on the same grid). An open-loop control cannot react
to the noise or to φ, which is exactly the weakness the paper points out; for
deterministic problems without φ, V_ol converges to V as T grows and the grid is refined.

Discretisation: Hermite–Simpson collocation (separated form, midpoint states and
controls) on a time grid graded towards t = 0, where the trajectories move fastest.
The Riccati equation enters the NLP as equality constraints on P = LLᵀ (diag L ≥ 0), so
P and its dependence on ρ are exact in both strategies.

* nested: one NLP in the trajectories with ρ as a parameter; d∫V_ol/dρ is the envelope
  gradient, the NLP's parameter multiplier λ_ρ (IPOPT with exact Hessians, tight tol);
* simultaneous: one NLP in ρ and every trajectory together.

Exit-time problems (boundary cost M on ∂𝕏, every stochastic problem here) use single
shooting instead: Euler–Maruyama (stochastic) or RK4 (deterministic) steps with the
controls u_k as the only unknowns, and the exit replaced by a smoothed survival weight
s_{k+1} = s_k · sigmoid(dist(x_{k+1}, ∂𝕏)/ε), ε = ``smoothing`` × the domain's half-width:

    cost = Σ_k s_k h_k e^{−γt_k} ℓ(x_k, u_k) + Σ_k (s_k − s_{k+1}) e^{−γt_{k+1}} M(π(x_{k+1})) + s_K e^{−γT} V_T(x_K),

with π the projection onto ∂𝕏, and V_T, for paths still inside at T, the LQR value
xᵀPx + c of the linearisation (γ > 0; P by Riccati constraints as above) or M(π(x_T)). The exact
indicator is not differentiable; the smoothing is part of this baseline's error, as
are the step and the finite scenario set. This is the sample-average open-loop method
the paper criticises: one control sequence per initial state for all noise paths.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Optional, final

import casadi as ca
import numpy as np

from ...domains import gauss_legendre_box
from ...errors import SettingError, SolverNotApplicableError
from ...heartbeat import stage
from ...interrupts import SignalStop
from ...problem import Problem
from ...vocabulary import InnerStatus
from ..base import AlgebraicSolver, HJBSolution, SimultaneousNLP, ValueFunction
from .nlp import build, controls, guess

__all__ = ["TrajoptSolver", "OpenLoopValue"]


class OpenLoopValue(ValueFunction):
    """Optimal open-loop costs at the initial states, with the controls that achieve them.

    It is not a function of x: ``value`` answers only at the initial states, and there
    is no gradient (no feedback law). :mod:`codesign.simulation` replays the controls.
    """

    #: The ``kind`` of its ``to_dict()``: what :func:`codesign.registry.value_function_from_dict` reads.
    KIND = "trajopt"

    def symbolic(self, x):
        raise NotImplementedError("the open-loop baseline (trajopt) has no feedback law: its controls are "
                                  "open-loop trajectories from its initial states, not a function of x")

    def __init__(self, rho, nodes, weights, values, times, controls, piecewise_constant=False):
        self.rho = np.asarray(rho, float)
        self.nodes = np.asarray(nodes, float)
        self.weights = np.asarray(weights, float)
        self.values = np.asarray(values, float)
        self.times = np.asarray(times, float)
        self.controls = np.asarray(controls, float)  # (N, K + 1, m) at the grid points
        #: True: u is held on each step (shooting); False: linear between grid points (collocation)
        self.piecewise_constant = bool(piecewise_constant)
        #: The NLP's primal solution, which warm-starts the next solve (None for a rebuilt one).
        self.primal: Optional[np.ndarray] = None

    def value(self, X):
        X = np.atleast_2d(np.asarray(X, float))
        out = np.empty(len(X))
        for k, x in enumerate(X):
            hit = np.flatnonzero(np.all(np.abs(self.nodes - x) <= 1e-12 * (1 + np.abs(x)), axis=1))
            if not len(hit):
                raise ValueError("an open-loop solution is known only at its initial states (see .nodes)")
            out[k] = self.values[hit[0]]
        return out

    def gradient(self, X):
        raise NotImplementedError("an open-loop solution has no value-function gradient (no feedback law)")

    def hessian(self, X):
        raise NotImplementedError("an open-loop solution has no value-function Hessian")

    def to_dict(self):
        return {"kind": self.KIND, "rho": self.rho.tolist(), "nodes": self.nodes.tolist(),
                "weights": self.weights.tolist(), "values": self.values.tolist(), "times": self.times.tolist(),
                "controls": self.controls.tolist(), "piecewise_constant": self.piecewise_constant}

    @classmethod
    def from_dict(cls, d):
        return cls(d["rho"], d["nodes"], d["weights"], d["values"], d["times"], d["controls"],
                   d.get("piecewise_constant", False))


@final
@dataclass(frozen=True)
class TrajoptSolver(AlgebraicSolver):
    """Open-loop direct collocation over initial states from ω (the baseline).

    Parameters
    ----------
    horizon
        T (None: 10 for regulators, where the LQR terminal cost accounts for the rest of
        the infinite horizon; 3 for exit-time problems).
    intervals
        Collocation intervals, or shooting steps, K on [0, T] (None: 50 for regulators,
        150 for exit-time problems).
    grading
        The grid t_k = T (e^{βk/K} − 1)/(e^β − 1) with β = grading (0: uniform).
    nodes_per_dim
        Initial states: the tensor Gauss rule of ω with this many nodes per dimension
        when the problem is deterministic and n ≤ 3.
    n_states
        Otherwise, this many samples of ω (equal weights); None: 64, or 16 for stochastic
        problems (each state carries ``n_scenarios`` paths).
    phi_order
        Gauss nodes per uncertain parameter φ (scenarios sharing the control).
    n_scenarios
        Stochastic problems: Brownian paths per initial state (sample average).
    smoothing
        Exit-time problems: the half-width ε of the survival step, relative to the
        domain's half-width (radius of a ball).
    seed
        Seeds the initial-state samples and the Brownian increments.
    states, weights
        Initial states (N, n) to solve from, with their weights (empty: equal) times ω's
        density, in place of ω's rule or samples (empty, the default: those).
    tol, max_iter
        IPOPT settings of the inner NLP.

    Examples
    --------
    >>> import codesign
    >>> solver = codesign.TrajoptSolver(intervals=40)
    >>> res = codesign.evaluate("planar", [2.0], solver)     # open-loop optimal J(2)  # doctest: +SKIP
    """

    horizon: Optional[float] = None
    intervals: Optional[int] = None
    grading: float = 3.0
    nodes_per_dim: int = 8
    n_states: Optional[int] = None
    phi_order: int = 3
    n_scenarios: int = 8
    smoothing: float = 0.01
    seed: int = 0
    tol: float = 1e-10
    max_iter: int = 3000
    #: Initial states (N, n) to solve from with ``weights`` (× ω's density) instead of ω's
    #: rule or samples (empty: those); the check of a result's time grid uses it.
    states: tuple = ()
    #: The states' weights (N,), relative (normalised with ω's density; empty: equal): a
    #: quadrature rule of one's own, e.g. the tensor Gauss rule of a 4-dimensional ω.
    weights: tuple = ()
    #: The nested strategy's compiled NLP of the last problem solved (one entry).
    _nlp_cache: dict = field(init=False, repr=False, compare=False, default_factory=dict)

    name = "trajopt"

    # ------------------------------------------------------------------ checks
    def __post_init__(self):
        """Settings that no problem could make right are refused when the solver is built."""
        bad = SettingError
        for name in ("n_states", "intervals"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int) and value >= 1):
                raise bad(f"trajopt: {name} must be ≥ 1 (None: automatic), got {value!r}")
        for name in ("nodes_per_dim", "phi_order", "n_scenarios", "max_iter"):
            if int(getattr(self, name)) < 1:
                raise bad(f"trajopt: {name} must be ≥ 1, got {getattr(self, name)!r}")
        if self.horizon is not None and not (0 < self.horizon < float("inf")):
            raise bad(f"trajopt: horizon must be positive and finite (None: automatic), got {self.horizon!r}")
        w = np.asarray(self.weights, float)
        if len(w) and not (len(self.states) and np.all(np.isfinite(w)) and np.all(w > 0)):
            raise bad("trajopt: weights must be positive and finite, one per state of `states` (which must be given)")
        if not (self.grading >= 0 and self.tol > 0 and self.smoothing > 0):
            raise bad("trajopt: tol and smoothing must be positive, grading ≥ 0")

    def check_applicable(self, problem: Problem) -> None:
        bad = SolverNotApplicableError
        n_x0 = self.nodes_per_dim ** problem.n if self._uses_rule(problem) else self._N(problem)
        size = n_x0 * self._n_scenarios(problem) * self._K(problem) * 2 * (problem.n_aug + problem.m)
        if size > 3e6:
            raise bad(f"trajopt: {n_x0} initial states × {self._n_scenarios(problem)} scenarios × "
                      f"{self._K(problem)} intervals make about {size:.2g} NLP variables (limit 3e6); "
                      "lower nodes_per_dim, n_states, n_scenarios or intervals")

    def _uses_rule(self, problem):
        return not problem.is_stochastic and problem.n <= 3 and not len(self.states)

    def _N(self, problem) -> int:
        if len(self.states):
            return len(self.states)
        return self.n_states if self.n_states is not None else (16 if problem.is_stochastic else 64)

    def _T(self, problem) -> float:
        return float(self.horizon) if self.horizon is not None else (10.0 if problem.is_regulator else 3.0)

    def _K(self, problem) -> int:
        return self.intervals if self.intervals is not None else (50 if problem.is_regulator else 150)

    def _n_scenarios(self, problem):
        return self.phi_order ** problem.p * (self.n_scenarios if problem.is_stochastic else 1)

    # ------------------------------------------------------------------ data
    def initial_states(self, problem: Problem):
        """Initial states (N, n) and their probability weights (N,)."""
        if len(self.states):
            X = np.asarray(self.states, float).reshape(-1, problem.n)
            w = np.asarray(self.weights, float) if len(self.weights) else np.full(len(X), 1.0 / len(X))
            if w.shape != (len(X),):
                raise SettingError(f"trajopt: weights has {w.size} entries for {len(X)} states; give one "
                                   "weight per state (or none, for equal weights)")
        elif self._uses_rule(problem):
            X, w = problem.domain.quadrature(self.nodes_per_dim)
        else:
            X = problem.domain.sample(np.random.default_rng(self.seed), self._N(problem))
            w = np.full(len(X), 1.0 / len(X))
        if problem.p:  # the density h of ω may depend on x only; φ is handled by scenarios
            h = problem.weight_density(np.hstack([X, np.zeros((len(X), problem.p))]))
        else:
            h = problem.weight_density(X)
        w = w * h
        return X, w / w.sum()

    def grid(self, problem: Problem) -> np.ndarray:
        K, T, b = self._K(problem), self._T(problem), self.grading
        if not problem.is_regulator:
            b = 0.0  # shooting: uniform steps (Euler–Maruyama increments of equal variance)
        s = np.arange(K + 1) / K
        return T * s if b == 0 else T * np.expm1(b * s) / math.expm1(b)

    def scenarios(self, problem: Problem):
        """φ values (S, p), weights (S,) and Brownian increments (S, K, w) or None."""
        if problem.p:
            lo = [u.low for u in problem.uncertain]
            hi = [u.high for u in problem.uncertain]
            phis, pw = gauss_legendre_box(lo, hi, self.phi_order)
        else:
            phis, pw = np.zeros((1, 0)), np.ones(1)
        if not problem.is_stochastic:
            return phis, pw, None
        S = self.n_scenarios
        t = self.grid(problem)
        wdim = problem.symbolic.sigma.shape[1]
        rng = np.random.default_rng(self.seed + 1)
        dW = rng.standard_normal((S, len(t) - 1, wdim)) * np.sqrt(np.diff(t))[None, :, None]
        phis = np.repeat(phis, S, axis=0)
        pw = np.repeat(pw, S) / S
        dW = np.tile(dW, (len(phis) // S, 1, 1))
        return phis, pw, dW

    # ------------------------------------------------------------------ the NLP
    def _ipopt(self, b) -> dict:
        opts = {"ipopt.tol": self.tol if b["kind"] == "collocation" else max(self.tol, 1e-8),
                "ipopt.max_iter": self.max_iter, "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
        opts.update({f"ipopt.{k}": v for k, v in b["ipopt"].items()})
        return opts

    def _nlp(self, problem: Problem):
        cache = self._nlp_cache.get("nested")
        if cache is not None and cache[0] is problem:
            return cache[1]
        rho = (ca.SX if problem.is_regulator else ca.MX).sym("rho", problem.l)
        b = build(self, problem, rho)
        stop = SignalStop(b["w"].shape[0])  # Ctrl-C and SIGTERM stop the solve at its next iteration
        nlp = ca.nlpsol("trajopt", "ipopt", {"x": b["w"], "p": rho, "f": b["integral"], "g": b["g"]},
                        {**self._ipopt(b), "iteration_callback": stop})
        costs = ca.Function("costs", [b["w"], rho], [b["costs"]])
        out = (nlp, costs, b, stop)
        self._nlp_cache["nested"] = (problem, out)  # the last problem's NLP only
        return out

    # ------------------------------------------------------------------ interface
    def solve(self, problem: Problem, rho, warm_start: Optional[HJBSolution] = None) -> HJBSolution:
        """Solve all open-loop problems at ρ; the envelope gradient comes from λ_ρ."""
        warm = warm_start is not None and isinstance(warm_start.value_function, OpenLoopValue)
        return self._solve(problem, rho, warm_start.value_function.primal if warm else None)

    def _solve(self, problem: Problem, rho, x0: Optional[np.ndarray]) -> HJBSolution:
        """:meth:`solve` from the NLP's primal start ``x0`` (None: the LQR guess)."""
        self.check_applicable(problem)
        rho = problem.check_rho(rho)
        t0 = time.perf_counter()
        nlp, costs, b, stop = self._nlp(problem)
        if x0 is None:
            x0 = guess(self, problem, rho, b)
        ng = b["g"].shape[0]
        stop.interrupted = False
        stage(f"trajopt at ρ = {np.round(rho, 6).tolist()}: IPOPT on {len(b['X0'])} open-loop problems "
              f"of {len(b['t']) - 1} intervals")
        with stop.handling():
            sol = nlp(x0=x0, p=rho, lbx=b["lbw"], ubx=b["ubw"], lbg=np.zeros(ng), ubg=np.zeros(ng))
        if stop.interrupted:  # the caller's interrupt handling takes it from here
            raise KeyboardInterrupt
        stats = nlp.stats()
        w = np.asarray(sol["x"]).ravel()
        integral = float(sol["f"])
        grad = -np.asarray(sol["lam_p"]).ravel()
        return self._solution(problem, rho, b, w, costs(w, rho), integral, grad, stats, time.perf_counter() - t0)

    def _solution(self, problem, rho, b, w, node_costs, integral, grad, stats, wall):
        ok = bool(stats.get("success", False)) and np.isfinite(integral)
        status = InnerStatus.SOLVED if ok else InnerStatus.FAILED
        K = len(b["t"]) - 1
        m = problem.m
        N = len(b["X0"])
        if b["kind"] == "shooting":  # piecewise-constant controls: repeat the last one at T
            nL = len(b["distinct"]) * (problem.n * (problem.n + 1) // 2) if b.get("closure") else 0
            U = w[nL:].reshape(N, K, m)
            U = np.concatenate([U, U[:, -1:]], axis=1)
            scheme = "Euler–Maruyama steps" if problem.is_stochastic else "RK4 steps"
        else:
            nL = len(b["distinct"]) * (problem.n * (problem.n + 1) // 2)
            per_node = m * (2 * K + 1) + len(b["phis"]) * 2 * problem.n_aug * K
            U = np.stack([w[nL + i * per_node: nL + i * per_node + m * (K + 1)].reshape(K + 1, m)
                          for i in range(N)])
            scheme = "Hermite–Simpson intervals"
        U = controls(problem, rho, U)  # the inputs themselves, where the NLP's variables are normalised
        nodes = b["X0"] if not problem.p else np.hstack([b["X0"], np.zeros((N, problem.p))])
        vf = OpenLoopValue(rho, nodes, b["w0"], np.asarray(node_costs).ravel(), b["t"], U,
                           piecewise_constant=b["kind"] == "shooting")
        vf.primal = w  # the NLP solution, to warm-start the next solve
        vf.solver = self  # the settings it rests on, for the check of its quadrature and time grid
        T = float(b["t"][-1])
        msg = (f"{N} open-loop trajectories × {len(b['phis'])} scenario(s), {K} {scheme} on [0, {T:g}]; "
               f"IPOPT: {stats.get('return_status')}")
        info = {"n_initial_states": N, "n_scenarios": len(b["phis"]), "intervals": K, "horizon": T,
                "ipopt_iterations": int(stats.get("iter_count", 0)), "wall_time_s": wall}
        if not ok:
            info["ipopt_status"] = str(stats.get("return_status", "unknown"))
        return HJBSolution(problem=problem, rho=np.asarray(rho, float), integral_V=integral if ok else float("nan"),
                           grad_integral_V=grad if ok else np.full(problem.l, np.nan), value_function=vf,
                           residual=float("nan"), status=status, message=msg, solver=self.name,
                           nit=int(stats.get("iter_count", 0)), info=info)

    def simultaneous_formulation(self, problem: Problem, rho0) -> SimultaneousNLP:
        """ρ and every trajectory as NLP variables (the classic simultaneous co-design)."""
        self.check_applicable(problem)
        rho0 = problem.check_rho(rho0)
        rho = problem.symbolic.rho if problem.is_regulator else ca.MX.sym("rho", problem.l)
        b = build(self, problem, rho)
        costs = ca.Function("costs", [b["w"], rho], [b["costs"]])
        integral = ca.Function("I", [b["w"], rho], [b["integral"]])
        start = self.solve(problem, rho0)
        z0 = start.value_function.primal if start.success else guess(self, problem, rho0, b)

        def finish(rho_star, z):
            # the gradient at the optimum: the envelope of the inner problem at fixed ρ*
            sol = self._solve(problem, rho_star, np.asarray(z, float))
            if not sol.success:
                return sol
            return self._solution(problem, rho_star, b, z, costs(z, rho_star), float(integral(z, rho_star)),
                                  sol.grad_integral_V, {"success": True, "return_status": "Solve_Succeeded",
                                                        "iter_count": sol.nit}, 0.0)

        return SimultaneousNLP(rho=rho, z=b["w"], constraints=b["g"], integral_V=b["integral"], z0=z0,
                               finish=finish, z_lower=b["lbw"], z_upper=b["ubw"], ipopt_options=b["ipopt"])
