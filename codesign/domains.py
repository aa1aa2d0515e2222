"""State domains 𝕏: a box or a ball, with sampling, moments and quadrature.

The weighting ω of the co-design objective is uniform on the domain by default
(paper eq. (9) with ω ≡ 1/|𝕏|); the moments below are those of that uniform law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ProblemDefinitionError

__all__ = ["Box", "Ball", "gauss_legendre_box", "ball_quadrature"]


def _as_vector(values, what: str) -> tuple[float, ...]:
    arr = np.atleast_1d(np.asarray(values, dtype=float))
    if arr.ndim != 1 or arr.size == 0:
        raise ProblemDefinitionError(f"{what} must be a non-empty 1-D list of numbers, got {values!r}")
    if not np.all(np.isfinite(arr)):
        raise ProblemDefinitionError(f"{what} must be finite, got {values!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class Box:
    """The box 𝕏 = {x : lower ≤ x ≤ upper}.

    Parameters
    ----------
    lower, upper
        Corner coordinates, each of length n, with lower < upper componentwise.

    Examples
    --------
    >>> from codesign import Box
    >>> box = Box((-1, -1), (1, 1))
    >>> box.dim
    2
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def __post_init__(self):
        lo = _as_vector(self.lower, "Box.lower")
        hi = _as_vector(self.upper, "Box.upper")
        if len(lo) != len(hi):
            raise ProblemDefinitionError(
                f"Box.lower has {len(lo)} entries but Box.upper has {len(hi)}; give one bound per state"
            )
        if not all(a < b for a, b in zip(lo, hi)):
            raise ProblemDefinitionError(f"Box needs lower < upper in every coordinate, got {lo} and {hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @property
    def dim(self) -> int:
        return len(self.lower)

    @property
    def volume(self) -> float:
        return float(np.prod(np.subtract(self.upper, self.lower)))

    def contains(self, x) -> np.ndarray:
        x = np.atleast_2d(x)
        return np.all((x >= np.array(self.lower)) & (x <= np.array(self.upper)), axis=-1)

    def mean(self) -> np.ndarray:
        """E_ω[x] for ω uniform on the box, shape (n,)."""
        return 0.5 * (np.array(self.lower) + np.array(self.upper))

    def second_moment(self) -> np.ndarray:
        """E_ω[x xᵀ] for ω uniform on the box, shape (n, n)."""
        mu = self.mean()
        var = (np.array(self.upper) - np.array(self.lower)) ** 2 / 12.0
        return np.diag(var) + np.outer(mu, mu)

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Uniform samples in the box, shape (count, n)."""
        return rng.uniform(self.lower, self.upper, size=(count, self.dim))

    def sample_boundary(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Samples uniform on ∂𝕏 (area-weighted over the faces), shape (count, n)."""
        lo, hi = np.array(self.lower), np.array(self.upper)
        x = self.sample(rng, count)
        if self.dim == 1:
            return np.where(rng.random((count, 1)) < 0.5, lo, hi)
        widths = hi - lo
        face_area = 1.0 / widths  # each pair of faces' area Π w / wᵢ, over Π w (which overflows in high dimension)
        axis = rng.choice(self.dim, size=count, p=face_area / face_area.sum())
        side = rng.random(count) < 0.5
        x[np.arange(count), axis] = np.where(side, lo[axis], hi[axis])
        return x

    def boundary_point(self) -> np.ndarray:
        """One point of ∂𝕏 (the centre of the face x₀ = upper₀)."""
        p = self.mean()
        p[0] = self.upper[0]
        return p

    def product(self, other: "Box") -> "Box":
        """The box self × other (used to append uncertain parameters to the state)."""
        return Box(self.lower + other.lower, self.upper + other.upper)

    def quadrature(self, order: int) -> tuple[np.ndarray, np.ndarray]:
        """Tensor Gauss–Legendre rule for ∫ω(x) h(x) dx with ω uniform.

        Exact for polynomials of degree ≤ 2·order − 1 in each coordinate. Returns nodes
        of shape (order**n, n) and weights of shape (order**n,) summing to 1.
        """
        return gauss_legendre_box(self.lower, self.upper, order)

    # ---------------------------------------------------------------- geometry
    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) corners of the smallest box holding the domain."""
        return np.array(self.lower), np.array(self.upper)

    def center_and_half_widths(self) -> tuple[np.ndarray, np.ndarray]:
        """The centre and the half-width per coordinate (the input normalisation of a network)."""
        lo, hi = self.bounding_box()
        return 0.5 * (lo + hi), 0.5 * (hi - lo)

    def extent(self) -> float:
        """The largest |coordinate| of a point of the domain."""
        return float(np.max(np.abs(np.concatenate([self.lower, self.upper]))))

    def section_outline(self) -> np.ndarray:
        """∂𝕏 in the (x1, x2) plane through the centre, as a closed polyline (K, 2), for figures."""
        lo, hi = self.bounding_box()
        return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]], [lo[0], lo[1]]])

    def distance_inside(self, X) -> np.ndarray:
        """Distance to ∂𝕏, positive inside, (N,)."""
        lo, hi = self.bounding_box()
        return np.min(np.minimum(X - lo, hi - X), axis=1)

    def outward_normal(self, X) -> np.ndarray:
        """The outward unit normal of the nearest face, (N, n)."""
        lo, hi = self.bounding_box()
        k = np.argmin(np.concatenate([X - lo, hi - X], axis=1), axis=1)
        nrm = np.zeros_like(X)
        n = X.shape[1]
        nrm[np.arange(len(X)), k % n] = np.where(k < n, -1.0, 1.0)
        return nrm

    def crossing_fraction(self, x0, x1) -> np.ndarray:
        """s in [0, 1] with x0 + s(x1 − x0) on ∂𝕏 (x0 inside, x1 outside), (N,)."""
        lo, hi = self.bounding_box()
        dx = x1 - x0
        with np.errstate(divide="ignore", invalid="ignore"):
            s_hi = np.where(dx > 0, (hi - x0) / dx, np.inf)
            s_lo = np.where(dx < 0, (lo - x0) / dx, np.inf)
        return np.clip(np.min(np.minimum(s_hi, s_lo), 1), 0, 1)

    def project_to_boundary(self, X) -> np.ndarray:
        """The nearest point of ∂𝕏 (onto the nearest face), (N, n)."""
        lo, hi = self.bounding_box()
        k = np.argmin(np.concatenate([X - lo, hi - X], axis=1), axis=1)
        n = X.shape[1]
        Y = X.copy()
        i = np.arange(len(X))
        Y[i, k % n] = np.where(k < n, lo[k % n], hi[k % n])
        return Y


@dataclass(frozen=True)
class Ball:
    """The open ball 𝕏 = {x ∈ ℝⁿ : ‖x − center‖ < radius}.

    Parameters
    ----------
    dim
        The dimension n.
    radius
        R > 0.
    center
        Defaults to the origin.

    Examples
    --------
    >>> from codesign import Ball
    >>> ball = Ball(dim=3, radius=2.0)
    >>> ball.dim, ball.radius
    (3, 2.0)
    """

    dim: int
    radius: float
    center: tuple[float, ...] | None = None

    def __post_init__(self):
        if not isinstance(self.dim, (int, np.integer)) or self.dim < 1:
            raise ProblemDefinitionError(f"Ball.dim must be a positive integer, got {self.dim!r}")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ProblemDefinitionError(f"Ball.radius must be positive and finite, got {self.radius!r}")
        c = (0.0,) * int(self.dim) if self.center is None else _as_vector(self.center, "Ball.center")
        if len(c) != self.dim:
            raise ProblemDefinitionError(f"Ball.center has {len(c)} entries but dim is {self.dim}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "dim", int(self.dim))
        object.__setattr__(self, "radius", float(self.radius))

    @property
    def volume(self) -> float:
        n = self.dim
        return math.pi ** (n / 2) / math.gamma(n / 2 + 1) * self.radius**n

    def contains(self, x) -> np.ndarray:
        x = np.atleast_2d(x)
        return np.linalg.norm(x - np.array(self.center), axis=-1) <= self.radius

    def mean(self) -> np.ndarray:
        return np.array(self.center)

    def second_moment(self) -> np.ndarray:
        """E_ω[x xᵀ] = R²/(n+2)·I + c cᵀ for ω uniform on the ball."""
        c = np.array(self.center)
        return self.radius**2 / (self.dim + 2) * np.eye(self.dim) + np.outer(c, c)

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Uniform samples in the ball: a uniform direction times R·U^{1/n}."""
        d = rng.standard_normal((count, self.dim))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        r = self.radius * rng.random((count, 1)) ** (1.0 / self.dim)
        return np.array(self.center) + r * d

    def sample_radial(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Samples with a uniform direction and a radius uniform on [0, R]: every distance
        from the centre is drawn as often. Uniform samples put a fraction 2⁻ⁿ of their mass
        within R/2 of the centre (none of a batch of 1000 at n = 100); these do not thin out
        with n. In one dimension they are uniform samples."""
        d = rng.standard_normal((count, self.dim))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.array(self.center) + self.radius * rng.random((count, 1)) * d

    def sample_boundary(self, rng: np.random.Generator, count: int) -> np.ndarray:
        d = rng.standard_normal((count, self.dim))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.array(self.center) + self.radius * d

    def boundary_point(self) -> np.ndarray:
        p = np.array(self.center)
        p[0] += self.radius
        return p

    def quadrature(self, order: int) -> tuple[np.ndarray, np.ndarray]:
        """Product cubature for ∫ω(x) h(x) dx with ω uniform on the ball.

        Radial Gauss–Jacobi (weight r^{n−1}) × hyperspherical Gauss–Gegenbauer levels ×
        2·order equally spaced angles on the last circle. Exact for polynomials of total
        degree ≤ 2·order − 1. Returns nodes (order^{n−1}·2·order, n) and weights summing to 1.
        """
        return ball_quadrature(self.dim, self.radius, self.center, order)

    # ---------------------------------------------------------------- geometry
    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) corners of the smallest box holding the ball."""
        c = np.asarray(self.center)
        return c - self.radius, c + self.radius

    def center_and_half_widths(self) -> tuple[np.ndarray, np.ndarray]:
        """The centre and the radius in every coordinate (the input normalisation of a network)."""
        return np.array(self.center), np.full(self.dim, self.radius)

    def extent(self) -> float:
        """A bound on |coordinate| over the ball: max |c_i| + R."""
        return float(np.max(np.abs(self.center)) + self.radius)

    def section_outline(self) -> np.ndarray:
        """The circle of the sphere in the (x1, x2) plane through the centre (K, 2), for figures."""
        th = np.linspace(0, 2 * np.pi, 200)
        return np.stack([self.center[0] + self.radius * np.cos(th), self.center[1] + self.radius * np.sin(th)], 1)

    def distance_inside(self, X) -> np.ndarray:
        """Distance to the sphere, positive inside, (N,)."""
        return self.radius - np.linalg.norm(X - np.asarray(self.center), axis=1)

    def outward_normal(self, X) -> np.ndarray:
        """The outward unit normal of the sphere through X's direction, (N, n)."""
        d = X - np.asarray(self.center)
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)

    def crossing_fraction(self, x0, x1) -> np.ndarray:
        """s in [0, 1] with x0 + s(x1 − x0) on the sphere (x0 inside, x1 outside), (N,)."""
        c = np.asarray(self.center)
        a0, dx = x0 - c, x1 - x0
        A = np.sum(dx * dx, 1)
        B = 2 * np.sum(a0 * dx, 1)
        C = np.sum(a0 * a0, 1) - self.radius**2
        return np.clip((-B + np.sqrt(np.maximum(B * B - 4 * A * C, 0))) / np.maximum(2 * A, 1e-300), 0, 1)

    def project_to_boundary(self, X) -> np.ndarray:
        """The nearest point of the sphere, (N, n)."""
        c = np.asarray(self.center)
        d = X - c
        return c + self.radius * d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)


def _sphere_rule(dim: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Centrally symmetric product rule on the unit sphere S^{dim−1}, exact to degree 2·order − 1."""
    from scipy.special import roots_jacobi

    if dim == 1:
        return np.array([[-1.0], [1.0]]), np.array([0.5, 0.5])
    if dim == 2:
        m = 2 * order
        th = 2 * np.pi * (np.arange(m) + 0.5) / m
        return np.stack([np.cos(th), np.sin(th)], axis=1), np.full(m, 1.0 / m)
    a = (dim - 3) / 2
    t, wt = roots_jacobi(order, a, a)
    sub, wsub = _sphere_rule(dim - 1, order)
    pts = np.concatenate([np.repeat(t, len(sub))[:, None],
                          np.sqrt(1 - t**2).repeat(len(sub))[:, None] * np.tile(sub, (order, 1))], axis=1)
    w = np.outer(wt, wsub).ravel()
    return pts, w / w.sum()


def ball_quadrature(dim: int, radius: float, center, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and probability weights of the uniform law on a ball (see Ball.quadrature)."""
    from scipy.special import roots_jacobi

    if order < 1:
        raise ValueError(f"quadrature order must be ≥ 1, got {order}")
    s, wr = roots_jacobi(order, 0.0, dim - 1.0)  # weight (1 + s)^{dim−1} on [−1, 1]
    r = radius * (1 + s) / 2
    dirs, wd = _sphere_rule(dim, order)
    nodes = (r[:, None, None] * dirs[None, :, :]).reshape(-1, dim) + np.asarray(center, float)
    w = np.outer(wr / wr.sum(), wd).ravel()
    return nodes, w / w.sum()


def gauss_legendre_box(lower, upper, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Tensor Gauss–Legendre nodes and probability weights on a box (see Box.quadrature)."""
    if order < 1:
        raise ValueError(f"quadrature order must be ≥ 1, got {order}")
    t, w = np.polynomial.legendre.leggauss(order)
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    axes = [0.5 * (h - l) * t + 0.5 * (h + l) for l, h in zip(lo, hi)]
    grids = np.meshgrid(*axes, indexing="ij")
    nodes = np.stack([g.reshape(-1) for g in grids], axis=1)
    wgrid = np.meshgrid(*([0.5 * w] * len(lo)), indexing="ij")
    weights = np.prod(np.stack([g.reshape(-1) for g in wgrid], axis=1), axis=1)
    return nodes, weights
