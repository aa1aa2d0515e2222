"""The CasADi form of a problem: SX expressions of every function and compiled float64 evaluators."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ..backend import CasadiOps
from ..errors import ProblemDefinitionError
from .batched import batched_call

__all__ = ["SymbolicProblem"]


class SymbolicProblem:
    """CasADi SX expressions of a :class:`Problem` and compiled float64 evaluators.

    Symbols: ``x`` (n), ``phi`` (p), ``rho`` (l); ``xa = [x; phi]``. Expressions with
    ``_phys`` are the user's (n rows); the others are padded with zero rows for φ.
    """

    _MATRIX_VALUED = ("input_matrix", "diffusion")
    _SCALAR_VALUED = ("state_cost", "terminal_cost", "exact_value")

    def __init__(self, problem):
        self.problem = pb = problem
        be = CasadiOps()
        self.x = x = ca.SX.sym("x", pb.n)
        self.phi = phi = ca.SX.sym("phi", pb.p)
        self.rho = rho = ca.SX.sym("rho", pb.l)
        self.xa = xa = ca.vertcat(x, phi)
        n, m, p = pb.n, pb.m, pb.p

        self.f_phys = self._call("drift", xa, rho, be, expect=(n, 1))
        self.g_phys = self._call("input_matrix", xa, rho, be, expect=(n, m))
        self.L = self._call("state_cost", xa, rho, be, expect=(1, 1))
        self.f = ca.vertcat(self.f_phys, ca.SX.zeros(p, 1))
        self.g = ca.vertcat(self.g_phys, ca.SX.zeros(p, m))
        if pb.diffusion is not None:
            self.sigma_phys = self._call("diffusion", xa, rho, be, expect=(n, None))
            self.sigma = ca.vertcat(self.sigma_phys, ca.SX.zeros(p, self.sigma_phys.shape[1]))
        else:
            self.sigma_phys = self.sigma = None
        self.M = self._call("terminal_cost", xa, rho, be, expect=(1, 1)) if pb.terminal_cost is not None else None
        self.V_exact = self._call("exact_value", xa, rho, be, expect=(1, 1)) if pb.exact_value else None
        #: The input bounds a(ρ), (m, 1), of a bounded problem (None when unbounded).
        self.u_max = self._call_limit(rho, be) if pb.control_limit is not None else None
        if pb.design_cost is not None:
            self.Jp = self._call_design_cost(rho, be)
        else:
            self.Jp = ca.SX(0.0)

        args = [x, phi, rho] if p else [x, rho]
        fns = {"drift": ca.Function("drift", args, [self.f]),
               "input_matrix": ca.Function("input_matrix", args, [self.g]),
               "state_cost": ca.Function("state_cost", args, [self.L])}
        if self.sigma is not None:
            fns["diffusion"] = ca.Function("diffusion", args, [self.sigma])
        if self.M is not None:
            fns["terminal_cost"] = ca.Function("terminal_cost", args, [self.M])
            fns["terminal_cost_drho"] = ca.Function("terminal_cost_drho", args, [ca.gradient(self.M, rho)])
        if self.V_exact is not None:
            fns["exact_value"] = ca.Function("exact_value", args, [self.V_exact])
        fns["design_cost"] = ca.Function("design_cost", [rho], [self.Jp])
        if self.u_max is not None:
            fns["control_limit"] = ca.Function("control_limit", [rho], [self.u_max])
        if pb.weighting is not None:
            try:
                h = ca.SX(pb.weighting(xa, be))
            except Exception as e:
                raise ProblemDefinitionError(
                    f"problem {pb.name!r}: weighting(x, be) raised {type(e).__name__}: {e}") from None
            if h.shape != (1, 1) or ca.depends_on(h, rho):
                raise ProblemDefinitionError(
                    f"problem {pb.name!r}: weighting must return a scalar of x alone, got shape {h.shape}")
            fns["weighting"] = ca.Function("weighting", [xa], [h])
        fns["design_cost_grad"] = ca.Function("design_cost_grad", [rho], [ca.gradient(self.Jp, rho)])

        z = ca.DM.zeros(n)
        at0 = lambda e: ca.substitute(e, x, z)  # noqa: E731
        A = at0(ca.jacobian(self.f_phys, x))
        B = at0(self.g_phys)
        Q = at0(0.5 * ca.hessian(self.L, x)[0])
        q0 = at0(self.L)
        Sig = at0(self.sigma_phys @ self.sigma_phys.T) if self.sigma is not None else ca.SX.zeros(n, n)
        d = lambda e: ca.jacobian(ca.vec(e), rho)  # noqa: E731
        #: SX expressions of (A, B, Q, q0, σσᵀ) at x = 0, functions of (phi, rho).
        self.lq_expressions = (A, B, Q, q0, Sig)
        fns["lq"] = ca.Function("lq", [phi, rho], [A, B, Q, q0, Sig, d(A), d(B), d(Q), d(q0), d(Sig)])
        self.functions = fns
        self._uses_phi = bool(p)
        #: J_p(ρ) and ∇J_p(ρ) as CasADi functions (callable on SX, MX or numbers).
        self.design_cost_function = fns["design_cost"]
        self.design_cost_gradient_function = fns["design_cost_grad"]
        #: (A, B, Q, q0, σσᵀ) at x = 0 and their ρ-Jacobians, a function of (φ, ρ).
        self.lq_function = fns["lq"]
        self.weighting_function = fns.get("weighting")
        #: a(ρ) as a CasADi function of ρ (bounded problems only).
        self.control_limit_function = fns.get("control_limit")
        #: f, g, L̂, σ and M as CasADi functions of (x, [φ,] ρ), for composing NLPs.
        self.drift_function, self.input_matrix_function = fns["drift"], fns["input_matrix"]
        self.state_cost_function = fns["state_cost"]
        self.diffusion_function, self.terminal_cost_function = fns.get("diffusion"), fns.get("terminal_cost")

    @functools.cached_property
    def exact_gradient_function(self) -> ca.Function:
        """∂ₓV_exact(x, ρ) as a CasADi function of (x_aug, ρ); needs ``exact_value``."""
        if self.V_exact is None:
            raise ValueError(f"problem {self.problem.name!r} has no exact_value")
        return ca.Function("exact_grad", [self.xa, self.rho], [ca.gradient(self.V_exact, self.xa)])

    @functools.cached_property
    def exact_hessian_function(self) -> ca.Function:
        """∂²ₓV_exact(x, ρ) as a CasADi function of (x_aug, ρ); needs ``exact_value``."""
        if self.V_exact is None:
            raise ValueError(f"problem {self.problem.name!r} has no exact_value")
        return ca.Function("exact_hess", [self.xa, self.rho], [ca.hessian(self.V_exact, self.xa)[0]])

    @functools.cached_property
    def _sparse_input(self):
        """g with its constant zeros removed (a matrix written from numbers holds its zeros as
        entries), and the (rows, cols) of its structural nonzeros where the sparse form pays."""
        from .sparse_input import sparse_pattern

        g = ca.sparsify(self.g_phys)
        return g, sparse_pattern(g)

    @property
    def input_pattern(self):
        """(rows, cols) of g's structural nonzeros where the sparse form pays, else None
        (:mod:`codesign.problem.sparse_input`)."""
        return self._sparse_input[1]

    @functools.cached_property
    def input_nonzeros_function(self) -> ca.Function:
        """g's structural nonzeros (in :attr:`input_pattern`'s order) as a function of ([x, φ,] ρ)."""
        g = self._sparse_input[0]
        args = [self.x, self.phi, self.rho] if self._uses_phi else [self.x, self.rho]
        return ca.Function("input_nonzeros", args, [ca.vertcat(*g.nonzeros()) if g.nnz() else ca.SX.zeros(0, 1)])

    @functools.cached_property
    def hamiltonian_drho_function(self) -> ca.Function:
        """∂_ρ[L̂ + pᵀ(f + g u)] at fixed (x, p, u), a function of ([x, φ,] ρ, p (n), u (m)) → (l, 1): the
        integrand of a fixed policy's design gradient (:mod:`codesign.outer.polish`)."""
        pb = self.problem
        p, u = ca.SX.sym("p", pb.n), ca.SX.sym("u", pb.m)
        H = self.L + ca.dot(p, self.f_phys + self.g_phys @ u)
        args = [self.x, self.phi, self.rho] if self._uses_phi else [self.x, self.rho]
        return ca.Function("hamiltonian_drho", args + [p, u], [ca.gradient(H, self.rho)])

    @functools.cached_property
    def bounded_hamiltonian_drho_function(self) -> ca.Function:
        """∂_ρ[L̂ + pᵀf + min_u (W(u) + uᵀgᵀp)] at fixed (x, p), a function of ([x, φ,] ρ, p (n)) → (l, 1):
        the design gradient's integrand where the inputs are bounded (the limit a(ρ) included)."""
        pb = self.problem
        p = ca.SX.sym("p", pb.n)
        H = self.L + ca.dot(p, self.f_phys) + self.control_hamiltonian(self.g_phys.T @ p)
        args = [self.x, self.phi, self.rho] if self._uses_phi else [self.x, self.rho]
        return ca.Function("bounded_hamiltonian_drho", args + [p], [ca.gradient(H, self.rho)])

    def control_hamiltonian(self, gTp):
        """min_u W(u) + uᵀ(gᵀp) as an expression of gᵀp (m, 1): −¼ (gᵀp)ᵀR⁻¹(gᵀp) when unbounded,
        else the actuator's minimum (:mod:`codesign.problem.actuator`)."""
        from .actuator import CASADI

        pb = self.problem
        if pb.actuator is None:
            return -0.25 * ca.bilin(ca.DM(np.linalg.inv(pb.control_weight)), gTp, gTp)
        return pb.actuator.hamiltonian_min(gTp, self.u_max, CASADI)

    def control_law(self, gTp):
        """The minimising control as an expression of gᵀp (m, 1) (:meth:`Problem.feedback`)."""
        from .actuator import CASADI

        pb = self.problem
        if pb.actuator is None:
            return -0.5 * ca.DM(np.linalg.inv(pb.control_weight)) @ gTp
        return pb.actuator.law(gTp, self.u_max, CASADI)

    def control_cost(self, u):
        """W(u) as an expression of u (m, 1): uᵀRu unless the saturation is ``tanh``."""
        from .actuator import CASADI

        pb = self.problem
        if pb.actuator is None or pb.actuator.kind == "clip":
            return ca.bilin(ca.DM(pb.control_weight), u, u)
        return pb.actuator.cost(u, self.u_max, CASADI)

    def _call_limit(self, rho, be):
        pb = self.problem
        lim = pb.control_limit
        try:
            out = lim(rho, be) if callable(lim) else np.asarray(lim, float)
            out = ca.SX(out) if callable(lim) else ca.SX(ca.DM(out.reshape(-1, 1)))
        except Exception as e:
            raise ProblemDefinitionError(
                f"problem {pb.name!r}: control_limit must be m = {pb.m} positive numbers or a function "
                f"u_max(rho, be) -> ({pb.m},); it raised {type(e).__name__}: {e}") from None
        if out.shape == (1, pb.m):
            out = out.T
        if out.shape != (pb.m, 1):
            raise ProblemDefinitionError(
                f"problem {pb.name!r}: control_limit must give one bound per input, m = {pb.m}, got shape {out.shape}")
        return out

    def _call(self, fname, xa, rho, be, expect):
        pb = self.problem
        fn = getattr(pb, fname)
        try:
            out = fn(xa, rho, be)
        except Exception as e:  # the user's code: report it with the problem's name
            raise ProblemDefinitionError(
                f"problem {pb.name!r}: {fname}(x, rho, be) raised {type(e).__name__}: {e}. "
                f"It is called per point with x of length {pb.n_aug} and rho of length {pb.l}, "
                "using be.vector/be.matrix/be.sin... from codesign.backend"
            ) from None
        try:
            out = ca.SX(out)
        except Exception:
            raise ProblemDefinitionError(
                f"problem {pb.name!r}: {fname} returned {type(out).__name__}, not an array of numbers or expressions"
            ) from None
        rows, cols = expect
        shape = out.shape
        ok = shape[0] == rows and (cols is None or shape[1] == cols)
        if not ok and cols == 1 and shape == (1, rows):
            out, ok = out.T, True
        if not ok:
            want = f"({rows}, {cols if cols is not None else 'w'})" if cols != 1 or rows == 1 else f"({rows},)"
            if fname == "input_matrix":
                want = f"an (n, m) = ({rows}, {cols}) matrix"
            elif fname == "diffusion":
                want = f"an (n, w) = ({rows}, w) matrix (w noise channels)"
            elif expect == (1, 1):
                want = "a scalar"
            raise ProblemDefinitionError(
                f"problem {pb.name!r}: {fname} must return {want}, but returned shape {shape}"
            )
        return out

    def _call_design_cost(self, rho, be):
        pb = self.problem
        try:
            out = ca.SX(pb.design_cost(rho, be))
        except Exception as e:
            raise ProblemDefinitionError(
                f"problem {pb.name!r}: design_cost(rho, be) raised {type(e).__name__}: {e}"
            ) from None
        if out.shape != (1, 1):
            raise ProblemDefinitionError(f"problem {pb.name!r}: design_cost must return a scalar, got shape {out.shape}")
        return out

    def evaluate(self, fname, X, rho):
        pb = self.problem
        if fname not in self.functions:
            raise ValueError(f"problem {pb.name!r} has no function {fname!r}")
        return self.evaluate_function(self.functions[fname], X, rho)

    def evaluate_function(self, F: ca.Function, X, rho):
        """A CasADi function of ([x, φ,] ρ) at the rows of X: (N,) for a scalar, (N, rows) for a
        vector, (N, rows, cols) for a matrix."""
        pb = self.problem
        fname = F.name()
        X = np.atleast_2d(np.asarray(X, dtype=float))
        N = X.shape[0]
        R = np.asarray(rho, dtype=float)
        args = [X[:, : pb.n], X[:, pb.n:], R] if self._uses_phi else [X, R]
        out = batched_call(F, args, N)[0]  # (N, rows, cols)
        if fname in self._SCALAR_VALUED:
            return out.reshape(N)
        if fname not in self._MATRIX_VALUED:  # vectors stay (N, rows), also for one row (n = 1, l = 1)
            return out.reshape(N, F.size1_out(0))
        return out
