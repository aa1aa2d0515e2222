"""The Galerkin solver's simultaneous NLP: ρ and the coefficients c solved together.

z = c (and, for regulators, a Lyapunov certificate); h(ρ, z) = J0⁻¹ r(c, ρ) = 0, the projected
HJB, preconditioned by its c-Jacobian J0 at the start. The start is the converged successive
approximation at ρ0. The projected HJB has other, non-stabilising roots; for regulators

- V ≥ 0 at the system's check points (the quadrature nodes, or fixed samples of ω for the
  exact system), and
- A_cl Y + Y A_clᵀ + I = 0 with Y = LLᵀ, which has a PSD solution only for a Hurwitz
  linearisation A_cl of the feedback at 0,

exclude them. ``finish`` re-solves from the LQR start at ρ* and compares the coefficients.
The NLP is built in MX, so the exact system's residual enters as a Callback (first
derivatives; IPOPT uses L-BFGS Hessians here in any case).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ...problem import Problem
from ...vocabulary import InnerStatus
from ..base import HJBSolution, SimultaneousNLP

__all__ = ["galerkin_simultaneous"]


def galerkin_simultaneous(problem: Problem, sysm, start: HJBSolution, rho0, resolve) -> SimultaneousNLP:
    """The NLP of ``sysm`` (a nodal or exact projected system) started from ``start`` at ρ0;
    ``resolve(ρ)`` is the solver's own solve, used by ``finish``."""
    nb, n, l = len(sysm.exponents), problem.n, problem.l
    rho, c = ca.MX.sym("rho", l), ca.MX.sym("c", nb)
    r, I = sysm.residual(c, rho)
    c_start = start.value_function.coefficients
    # Precondition: r̃ = J0⁻¹ r. The feasible set is the same, but the monomial basis's
    # ill-conditioning no longer reaches IPOPT.
    J0 = sysm.evaluate(c_start, rho0)[1]
    r = ca.DM(np.linalg.inv(J0)) @ r
    z, z0, zlo, cons, ineq = c, list(c_start), [-np.inf] * nb, [r], None
    if problem.is_regulator:
        ineq = sysm.values(c, rho).T  # V ≥ 0 at the check points
        phi_mid = problem.uncertain_midpoint
        x0 = ca.DM(np.concatenate([np.zeros(n), phi_mid]))
        P2 = 0.5 * sysm.value_fns["d2V"](x0, rho, c)[:n, :n]
        A, B = problem.symbolic.lq_function(ca.DM(phi_mid), rho)[:2]
        Rinv = ca.DM(np.linalg.inv(problem.control_weight))
        A_cl = A - 0.5 * problem.discount * ca.DM.eye(n) - B @ Rinv @ B.T @ P2
        il, iu = np.tril_indices(n), np.triu_indices(n)
        lv = ca.MX.sym("L", len(il[0]))
        place = np.zeros((n * n, len(il[0])))  # vec(L) = place @ lv (column-major)
        place[il[1] * n + il[0], np.arange(len(il[0]))] = 1.0
        L = ca.reshape(ca.DM(place) @ lv, n, n)
        Y = L @ L.T
        lyap = A_cl @ Y + Y @ A_cl.T + ca.DM.eye(n)
        cons.append(ca.vertcat(*[lyap[a, b] for a, b in zip(*iu)]))
        f0 = ca.Function("acl", [rho, c], [A_cl])
        A0 = np.asarray(f0(rho0, c_start))
        Y0 = sla.solve_continuous_lyapunov(A0, -np.eye(n))
        z = ca.vertcat(c, lv)
        z0 += np.linalg.cholesky(Y0)[il].tolist()
        zlo += np.where(il[0] == il[1], 0.0, -np.inf).tolist()

    def finish(rho_star, z_star):
        sol = resolve(rho_star)
        if not sol.success:
            return sol
        cz = np.asarray(z_star[:nb])
        gap = float(np.max(np.abs(sol.value_function.coefficients - cz)) / (1 + np.max(np.abs(cz))))
        if gap > 1e-6:
            return sol.rejected(InnerStatus.NOT_STABILISING,
                                "the simultaneous NLP reached a root of the projected HJB that is not the "
                                f"stabilising one (coefficients differ by {gap:.2e})", "galerkin")
        return sol

    # Exact Hessians of the projected HJB are strongly indefinite away from the start and
    # let IPOPT's first steps jump to other roots; L-BFGS steps stay on the branch.
    return SimultaneousNLP(rho=rho, z=z, constraints=ca.vertcat(*cons), integral_V=I,
                           z0=np.array(z0), finish=finish, z_lower=np.array(zlo), inequalities=ineq,
                           ipopt_options={"hessian_approximation": "limited-memory"})
