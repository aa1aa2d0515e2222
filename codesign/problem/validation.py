"""Validation of a problem definition: shapes, bounds, costs and a boundary condition that fits."""

from __future__ import annotations

import numpy as np

from ..domains import Ball, Box
from ..errors import ProblemDefinitionError

__all__ = ["validate"]


def _tuple(values, what, problem_name) -> tuple[float, ...]:
    try:
        arr = np.atleast_1d(np.asarray(values, dtype=float))
    except (TypeError, ValueError):
        raise ProblemDefinitionError(f"problem {problem_name!r}: {what} must be a list of numbers, got {values!r}")
    if arr.ndim != 1:
        raise ProblemDefinitionError(f"problem {problem_name!r}: {what} must be 1-D, got shape {arr.shape}")
    return tuple(float(v) for v in arr)


def _err(problem, msg: str) -> ProblemDefinitionError:
    return ProblemDefinitionError(f"problem {problem.name!r}: {msg}")


def validate(problem) -> None:
    """Check and normalise every field of a :class:`~codesign.problem.model.Problem` (called once, when built)."""
    name = problem.name
    err = lambda msg: ProblemDefinitionError(f"problem {name!r}: {msg}")  # noqa: E731
    for attr in ("n", "m"):
        v = getattr(problem, attr)
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise err(f"{attr} must be a positive integer, got {v!r}")
    if not isinstance(problem.domain, (Box, Ball)):
        raise err(f"domain must be a codesign.Box or codesign.Ball, got {type(problem.domain).__name__}")
    if problem.domain.dim != problem.n:
        raise err(f"the domain has dimension {problem.domain.dim} but the state has n = {problem.n}")
    for attr in ("drift", "input_matrix", "state_cost"):
        if not callable(getattr(problem, attr)):
            raise err(f"{attr} must be a function (x, rho, be) -> array; got {getattr(problem, attr)!r}")
    for attr in ("diffusion", "terminal_cost", "design_cost", "exact_value", "weighting"):
        v = getattr(problem, attr)
        if v is not None and not callable(v):
            raise err(f"{attr} must be a function or None; got {v!r}")

    try:
        R = np.atleast_2d(np.asarray(problem.control_weight, dtype=float))
    except (TypeError, ValueError):
        raise err(f"control_weight must be an (m, m) matrix of numbers, got {problem.control_weight!r}")
    if R.shape != (problem.m, problem.m):
        raise err(f"control_weight must have shape (m, m) = ({problem.m}, {problem.m}), got {R.shape}")
    if not np.all(np.isfinite(R)) or not np.allclose(R, R.T):
        raise err("control_weight R must be finite and symmetric")
    eig = np.linalg.eigvalsh(R)
    if eig.min() <= 0:
        raise err(f"control_weight R must be positive definite; its eigenvalues are {np.round(eig, 6).tolist()}")
    object.__setattr__(problem, "control_weight", R)
    _validate_limit(problem, R, err)

    rho0 = _tuple(problem.rho0, "rho0", name)
    lo = _tuple(problem.rho_lower, "rho_lower", name)
    hi = _tuple(problem.rho_upper, "rho_upper", name)
    if not (len(rho0) == len(lo) == len(hi)) or len(rho0) == 0:
        raise err(f"rho0, rho_lower and rho_upper must have the same length ≥ 1, got {len(rho0)}, {len(lo)}, {len(hi)}")
    for i, (a, r, b) in enumerate(zip(lo, rho0, hi)):
        if not a < b:
            raise err(f"design parameter {i} needs rho_lower < rho_upper, got {a} and {b}")
        if not a <= r <= b:
            raise err(f"rho0[{i}] = {r} lies outside its bounds [{a}, {b}]; choose a start inside them")
    object.__setattr__(problem, "rho0", np.array(rho0))
    object.__setattr__(problem, "rho_lower", np.array(lo))
    object.__setattr__(problem, "rho_upper", np.array(hi))
    names = problem.rho_names or tuple(f"rho{i + 1}" for i in range(len(rho0)))
    if len(names) != len(rho0):
        raise err(f"rho_names has {len(names)} names for {len(rho0)} design parameters")
    object.__setattr__(problem, "rho_names", tuple(names))

    if not (np.isfinite(problem.discount) and problem.discount >= 0):
        raise err(f"discount γ must be ≥ 0, got {problem.discount}")
    for attr in ("w_p", "w_c"):
        if not np.isfinite(getattr(problem, attr)):
            raise err(f"{attr} must be finite")
    if problem.uncertain and not isinstance(problem.domain, Box):
        raise err("uncertain parameters need a Box domain (𝕏 × Φ must be a box); a Ball is not supported")
    object.__setattr__(problem, "uncertain", tuple(problem.uncertain))

    problem.symbolic  # builds the CasADi expressions: checks shapes and callability
    check_limit_values(problem)
    check_finite_on_domain(problem)
    check_boundary_condition(problem)


def _validate_limit(problem, R, err) -> None:
    """``control_limit`` and ``saturation``: a known saturation, a diagonal R, m positive bounds."""
    from .actuator import SATURATIONS

    if problem.control_limit is None:
        if problem.saturation is not None:
            raise err(f"saturation={problem.saturation!r} needs a control_limit (the inputs' bounds); "
                      "give control_limit, or leave saturation out for an unbounded input")
        return
    sat = "clip" if problem.saturation is None else problem.saturation
    if sat not in SATURATIONS:
        raise err(f"saturation must be one of {', '.join(SATURATIONS)}, got {problem.saturation!r}")
    object.__setattr__(problem, "saturation", sat)
    if np.max(np.abs(R - np.diag(np.diag(R)))) > 0:
        raise err(f"bounded inputs need a diagonal control_weight R (each input saturates on its own), got "
                  f"{R.tolist()}; write the inputs so that R is diagonal")
    if callable(problem.control_limit):
        return
    try:
        a = np.atleast_1d(np.asarray(problem.control_limit, dtype=float))
    except (TypeError, ValueError):
        raise err(f"control_limit must be m = {problem.m} positive numbers or a function u_max(rho, be), "
                  f"got {problem.control_limit!r}") from None
    if a.shape != (problem.m,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise err(f"control_limit must be m = {problem.m} positive finite numbers, got {a.tolist()}")
    object.__setattr__(problem, "control_limit", tuple(float(v) for v in a))


def check_limit_values(problem) -> None:
    """A ρ-dependent limit a(ρ) must be positive and finite at ρ0, the bounds and between them."""
    if problem.control_limit is None or not callable(problem.control_limit):
        return
    lo, hi = problem.rho_lower, problem.rho_upper
    mid = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), problem.rho0)
    for rho in (problem.rho0, lo, hi, mid):
        if not np.all(np.isfinite(rho)):
            continue
        a = problem.control_limit_at(rho)
        if not np.all(np.isfinite(a)) or np.any(a <= 0):
            raise _err(problem, f"control_limit(rho) must be positive and finite for every design in the bounds; "
                                f"at rho = {rho.tolist()} it is {a.tolist()}")


def check_boundary_condition(problem) -> None:
    """V(0) = 0 needs a deterministic problem whose origin is an equilibrium of zero cost inside 𝕏."""
    if problem.terminal_cost is None:
        if problem.diffusion is not None:
            raise _err(problem, 
                "the regulator condition V(0) = 0 needs a deterministic problem, but a diffusion σ is given; "
                "give terminal_cost (Dirichlet data on the boundary) for a stochastic exit-time problem"
            )
        if not bool(problem.domain.contains(np.zeros(problem.n))[0]):
            raise _err(problem, "the regulator condition V(0) = 0 needs the origin inside the domain")
        z = np.zeros((1, problem.n_aug))
        if problem.uncertain:
            z[0, problem.n:] = [0.5 * (u.low + u.high) for u in problem.uncertain]
        f0 = problem.f(z, problem.rho0)
        l0 = problem.L(z, problem.rho0)
        if np.max(np.abs(f0)) > 1e-12 or abs(float(l0[0])) > 1e-12:
            raise _err(problem, 
                "the regulator condition V(0) = 0 needs the origin to be an equilibrium with zero cost, "
                f"but f(0) = {f0.ravel().tolist()} and L̂(0) = {float(l0[0])}"
            )

def check_finite_on_domain(problem) -> None:
    """f, g, σ, L̂, M finite at up to 2048 samples of 𝕏 (and 1/16 as many on a box's boundary) for ρ0 and both bounds.
    A smaller non-finite patch can still pass; a solve that meets it then fails (HJBSolution)."""
    rng = np.random.default_rng(0)
    # 2048 points find a non-finite patch of a few tenths of a percent of 𝕏 (80 missed a disc of
    # 0.8%); capped at about 2e6 entries of g and σ per call (d = 200: 64 points, as before, where
    # 2048 took 54 s)
    width = problem.n_aug * (problem.m + problem.noise_dim + 2)
    count = int(np.clip(2e6 / width, 64, 2048))
    X = problem.sample(rng, count)
    if isinstance(problem.domain, Box):
        X = np.vstack([X, problem.aug_domain.sample_boundary(rng, max(16, count // 16))])
    for rho in (problem.rho0, problem.rho_lower, problem.rho_upper):
        for fname in ("drift", "input_matrix", "diffusion", "state_cost", "terminal_cost"):
            if fname in ("diffusion", "terminal_cost") and getattr(problem, fname) is None:
                continue
            vals = problem.evaluate(fname, X, rho)
            if not np.all(np.isfinite(vals)):
                bad = X[~np.all(np.isfinite(vals.reshape(len(X), -1)), axis=1)][0]
                raise _err(problem, 
                    f"{fname} is not finite at x = {np.round(bad, 6).tolist()}, rho = {rho.tolist()} "
                    "inside the domain; it must be finite on the whole domain and for all designs in the bounds"
                )
    jp = problem.evaluate_design_cost(problem.rho0)
    if not np.isfinite(jp):
        raise _err(problem, f"design_cost is not finite at rho0 = {problem.rho0.tolist()}")
    if problem.weighting is not None:
        h = problem.weight_density(X)
        if not np.all(np.isfinite(h)) or np.any(h < 0) or not np.any(h > 0):
            raise _err(problem, "weighting h(x) must be finite, ≥ 0 on the domain and not identically zero")
