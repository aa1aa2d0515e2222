"""How the Galerkin solver integrates its projected equations, chosen before anything is built.

Three ways, in the order ``integration="auto"`` tries them:

- ``exact``: the problem is polynomial in the state (f, g, σ, L̂, M and ω's density; any
  functions of ρ) on a box or a ball about the origin. The integrals are closed-form monomial
  moments (:mod:`~codesign.hjb.galerkin.exact`); the cost grows with the number of basis
  functions and monomials, not like order^d.
- ``tensor``: the tensor Gauss cubature of ``quadrature_order`` nodes per coordinate (exact for
  polynomial integrands up to that order); its work grows like order^d.
- ``sobol``: a scrambled Sobol' set of ``sobol_points`` points (default the power of two ≥ 16
  per basis function, at least 4096) where the tensor rule would not fit. Its integration error
  is estimated by the two halves of the set (each a Sobol' net) and reported in
  ``solution.info``.

Each plan estimates the memory its build needs and is refused, with its numbers, where that
exceeds what the machine has or the solver's work limit.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ...domains import Ball
from ...errors import SolverNotApplicableError
from ...sizes import available_memory
from ...problem import Problem
from .exact import bubble_exponents, exact_degree
from .moments import Monomials, moment_matrix_nnz
from .polynomial import NotPolynomial, PolynomialData, problem_polynomials

__all__ = ["Plan", "plan", "basis_size", "refuse_basis_size", "MAX_WORK", "BYTES_PER_WORK_ENTRY", "MAX_MOMENT_ENTRIES"]

#: Refuse a nodal system whose nodes × basis × (n_aug + 1) work exceeds this many entries.
MAX_WORK = 2e8
#: Peak memory of a nodal build per entry of that work: measured 390–520 bytes on the
#: stochastic LQR (d = 3…6, degree 2…6), mostly CasADi's per-node work vectors; 600 leaves a margin.
BYTES_PER_WORK_ENTRY = 600
#: Refuse an exact system with more moment entries than this.
MAX_MOMENT_ENTRIES = 3e8
#: Peak memory of an exact build per moment entry (the sparse matrix, its COO form and the
#: block temporaries); the other arrays are counted separately.
BYTES_PER_MOMENT_ENTRY = 64
#: Refuse to enumerate more monomials than this.
MAX_MONOMIALS = 3_000_000


#: Bytes per squared basis function of any plan's dense arrays (the Galerkin matrix, its
#: factorisation and the CasADi Jacobian's blocks): the least a basis of nb functions needs.
BYTES_PER_BASIS_PAIR = 48


def basis_size(n: int, degrees, n_phi: int = 0, phi_degree: int = 0, hyperbolic: Optional[int] = None) -> int:
    """How many functions :func:`~.galerkin_basis.monomial_exponents` would give, counted, not enumerated."""
    x_count = sum(_count(n, d, hyperbolic) for d in set(degrees))
    phi_count = sum(math.comb(dp + n_phi - 1, n_phi - 1) for dp in range(phi_degree + 1)) if n_phi else 1
    return x_count * phi_count


@functools.lru_cache(maxsize=None)
def _count(n: int, d: int, limit: Optional[int]) -> int:
    if limit is None:
        return math.comb(d + n - 1, n - 1) if n else int(d == 0)
    if n <= 1:
        return int(n == 0 and d == 0 or n == 1 and d < limit)
    return sum(_count(n - 1, d - k, limit // (1 + k)) for k in range(min(d, limit - 1) + 1))


def refuse_basis_size(problem: Problem, nb: int, degree: int) -> None:
    """Refuse, before the basis is enumerated, a basis whose dense arrays alone exceed the memory."""
    need, have = BYTES_PER_BASIS_PAIR * float(nb) ** 2, available_memory()
    if need > 0.8 * have:
        raise SolverNotApplicableError(
            f"galerkin: degree {degree} in dimension {problem.n_aug} gives {nb:.4g} basis functions, whose dense "
            f"system alone needs about {need / 1e9:.3g} GB (this machine has {have / 1e9:.3g} GB available). "
            "Lower the degree, use index_set=hyperbolic, or use the pinn solver")


@dataclass
class Plan:
    """The chosen integration and its sizes."""

    integration: str
    basis_size: int
    nodes: int                      # quadrature or Sobol' nodes (0 for exact)
    monomials: int                  # monomials of the exact system's polynomials (0 for nodal)
    memory: float                   # estimated peak bytes of the build
    data: Optional[PolynomialData]  # the expansion, for exact
    reason: str                     # why this integration
    moment_entries: Optional[int] = None  # exact: entries of the moment matrix (None: not counted)
    universe: Optional[Monomials] = None  # exact: the monomials, handed to the build


def _polynomial(problem: Problem):
    """The problem's polynomial expansion, or the reason there is none."""
    dom = problem.aug_domain
    if problem.is_bounded:
        return None, (f"the inputs are bounded ({problem.saturation} saturation), so the projected "
                      "integrands are not polynomial")
    if isinstance(dom, Ball) and np.any(np.asarray(dom.center) != 0):
        return None, "the ball is not centred at the origin"
    try:
        return problem_polynomials(problem), ""
    except NotPolynomial as e:
        return None, f"not polynomial in the state ({e})"


def _nodal(problem: Problem, nb: int, nodes: int, integration: str, reason: str) -> Plan:
    """A rule's plan: deterministic problems tabulate the basis in NumPy (nodal.py, 8 bytes
    per node × basis × (n + 3), doubled for temporaries), stochastic ones build CasADi's nodal system."""
    if not problem.is_stochastic:
        memory = 16.0 * nodes * nb * (problem.n_aug + 3) + 8.0 * nb * nb * 4
        return Plan(integration, nb, nodes, 0, memory, None, reason)
    work = float(nodes) * nb * (problem.n_aug + 1)
    return Plan(integration, nb, nodes, 0, work * BYTES_PER_WORK_ENTRY, None, reason)


def _exact(problem: Problem, exps, data: PolynomialData) -> Plan:
    nb, nv = len(exps), problem.n_aug
    D = exact_degree(problem, exps, data)
    count = Monomials.count(nv, D)
    if count > MAX_MONOMIALS:  # not enumerated: the universe alone would take this much
        return Plan("exact", nb, 0, count, 8.0 * count * (nv + 1), data, "polynomial problem")
    U = Monomials(nv, D)
    Eb = bubble_exponents(problem)[0]
    E = np.asarray(exps, np.int64)
    supp = np.unique((U.code(E)[:, None] + U.code(Eb)[None, :]).ravel())
    rows = U.exponents[U.index(supp)]
    entries = moment_matrix_nnz(problem.aug_domain, rows, U.exponents)
    memory = (entries * BYTES_PER_MOMENT_ENTRY + 8.0 * nb * (2048 + 6 * nb) + 8.0 * count * (3 * nv + 4 * problem.n))
    return Plan("exact", nb, 0, count, memory, data, "polynomial problem", moment_entries=entries, universe=U)


def _fits(p: Plan, available: float, stochastic: bool) -> bool:
    if p.integration == "exact":
        return (p.moment_entries is not None and p.moment_entries <= MAX_MOMENT_ENTRIES
                and p.memory <= 0.8 * available)
    if not stochastic:
        return p.memory <= 0.8 * available
    return p.memory / BYTES_PER_WORK_ENTRY <= MAX_WORK and p.memory <= 0.8 * available


def plan(problem: Problem, exps, nb: int, integration: str, tensor_nodes: int, sobol_points: Optional[int],
         degree: int) -> Plan:
    """Choose the integration (or check the requested one) and refuse what would not fit."""
    available = available_memory()
    tried: list[Plan] = []
    why = "requested"
    if integration in ("auto", "exact"):
        data, why = _polynomial(problem)
        if data is not None:
            tried.append(_exact(problem, exps, data))
        elif integration == "exact":
            raise SolverNotApplicableError(f"galerkin: integration=exact needs a polynomial problem: {why}. "
                                           "Use integration=auto, tensor or sobol")
    if integration == "tensor" or (integration == "auto" and not tried):
        tried.append(_nodal(problem, nb, tensor_nodes, "tensor", why))
    if integration == "sobol" or (integration == "auto" and tried and tried[-1].integration == "tensor"):
        count = sobol_points or max(4096, 1 << math.ceil(math.log2(16 * max(nb, 1))))
        tried.append(_nodal(problem, nb, count, "sobol", f"{why}; the tensor rule would not fit"))
    for p in tried:
        if _fits(p, available, problem.is_stochastic):
            return p
    parts = []
    for p in tried:
        size = (f"{p.monomials:.3g} monomials" + (f" and {p.moment_entries:.3g} moment entries"
                                                   if p.moment_entries is not None
                                                   else f" (over the limit of {MAX_MONOMIALS:.0e})")
                if p.integration == "exact" else f"{p.nodes:.3g} nodes")
        parts.append(f"{p.integration} integration: {size}, about {p.memory / 1e9:.1f} GB of memory")
    raise SolverNotApplicableError(
        f"galerkin: degree {degree} in dimension {problem.n_aug} needs {nb} basis functions; "
        + "; ".join(parts) + f" (this machine has {available / 1e9:.1f} GB available; the limits are "
        f"{MAX_WORK:.0e} nodal work entries, {MAX_MONOMIALS:.0e} monomials and {MAX_MOMENT_ENTRIES:.0e} moment entries). Lower the degree, "
        "use index_set=hyperbolic, or use the pinn solver")
