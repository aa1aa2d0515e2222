"""A trained PINN at one fixed design: the value function the outer loop and ``simulate`` see."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Optional

import numpy as np

from ...errors import UsageError
from ...io import atomic_file
from ...problem import Problem
from ...vocabulary import InnerStatus
from ..base import HJBSolution, TorchValueFunction, exact_value_errors, hjb_residual, residual_samples

__all__ = ["PINNValue", "evaluated_solution"]


class PINNValue(TorchValueFunction):
    """A trained network at a fixed design, evaluated in float64 on the CPU."""

    #: The ``kind`` of its ``to_dict()``: what :func:`codesign.registry.value_function_from_dict` reads.
    KIND = "pinn"

    files = ("model.pt",)

    def __init__(self, net, rho, config: dict, problem: Optional[Problem] = None):
        import torch

        self.net = copy.deepcopy(net).to(device="cpu", dtype=torch.float64).eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.rho = torch.as_tensor(np.asarray(rho, float))
        self.config = dict(config)
        self.n_in = self.net.n_in
        self._M = None
        self._problem = problem
        self._M_moves = False  # whether M depends on x (else ∂ₓV̂ is the network's alone)
        if self.net.output == "ball_bubble":
            if problem is None:
                raise ValueError("a ball_bubble network needs its problem (for the Dirichlet data M)")
            self._M = problem.torch(dtype=torch.float64).terminal_cost
            self._M_moves = bool(__import__("casadi").depends_on(problem.symbolic.M, problem.symbolic.xa))

    def _x(self, X):
        import torch
        return torch.as_tensor(np.atleast_2d(np.asarray(X, float)))

    def torch_value(self, rho, x):
        """V̂(ρ, x) as a differentiable torch expression (float64)."""
        V = self.net(rho, x)
        if self._M is not None:
            V = V + self._M(x, rho.expand(x.shape[0], -1) if rho.ndim == 1 else rho)
        return V

    def torch_gradient(self, rho, x):
        """∂ₓV̂ by the network's written-out reverse pass (:meth:`ValueNetwork.value_and_input_gradient`),
        plus autograd of the Dirichlet data M where M depends on x."""
        import torch

        with torch.no_grad():
            grad = self.net.value_and_input_gradient(rho, x)[1]
        if self._M_moves:
            xm = x.detach().requires_grad_(True)
            with torch.enable_grad():
                M = self._M(xm, rho.expand(x.shape[0], -1) if rho.ndim == 1 else rho)
                grad = grad + torch.autograd.grad(M.sum(), xm)[0]
        return grad

    def symbolic(self, x):
        """V̂(ρ, x) at this design as an SX of the column x (:mod:`.symbolic`), M added for the bubble head."""
        import casadi as ca

        from .symbolic import network_expression

        V = network_expression(self.net, self.rho.numpy(), x)
        if self.net.output == "ball_bubble":
            s = self._problem.symbolic
            V = V + ca.substitute(s.M, ca.vertcat(s.xa, s.rho), ca.vertcat(x, ca.DM(self.rho.numpy())))
        return V

    def value(self, X):
        import torch
        with torch.no_grad():
            return self.torch_value(self.rho, self._x(X)).numpy()

    def gradient(self, X):
        return self.torch_gradient(self.rho, self._x(X)).numpy()

    def hessian(self, X):
        import torch
        x = self._x(X).requires_grad_(True)
        with torch.enable_grad():
            g = torch.autograd.grad(self.torch_value(self.rho, x).sum(), x, create_graph=True)[0]
            rows = [torch.autograd.grad(g[:, i].sum(), x, retain_graph=True)[0] for i in range(self.n_in)]
        return torch.stack(rows, dim=1).detach().numpy()

    def diffusion_term(self, X, sigma):
        """tr(σσᵀ ∂²ₓV̂) by the network's forward pass along σ's columns (exact, without the
        (N, n, n) Hessian; shared by the rows where σ is the same at every point); the Hessian's
        way for the quadratic heads and a Dirichlet data M that depends on x."""
        import torch

        from .network import QUADRATIC_HEADS

        sigma = np.asarray(sigma, float)
        if self.net.output in QUADRATIC_HEADS or self._M_moves:
            return super().diffusion_term(X, sigma)
        shared = bool(np.all(sigma == sigma[:1]))
        dirs = torch.as_tensor(sigma[0].T if shared else sigma.transpose(0, 2, 1))
        with torch.no_grad():
            return self.net.derivatives(self.rho, self._x(X), dirs, 1.0)[2].numpy()

    def to_dict(self):
        return {"kind": self.KIND, "rho": self.rho.tolist(), "config": self.config, "network": self.net.config(),
                "weights_file": "model.pt"}

    def save(self, out_dir) -> None:
        """Write the trained network to ``out_dir/model.pt`` (atomically)."""
        import torch

        with atomic_file(Path(out_dir) / "model.pt") as tmp:
            torch.save({"network": self.net.config(), "state_dict": self.net.state_dict(),
                        "rho": self.rho.tolist(), "config": self.config}, tmp)

    @classmethod
    def load(cls, path, problem: Optional[Problem] = None) -> "PINNValue":
        """Rebuild from ``model.pt``; a bubble-head network also needs its problem."""
        import torch

        from .network import ValueNetwork

        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
            net = ValueNetwork.from_config(data["network"]).to(torch.float64)
            net.load_state_dict(data["state_dict"])
        except FileNotFoundError:
            raise UsageError(f"{path} is missing: the result folder is incomplete") from None
        except Exception as e:  # a truncated or foreign file
            raise UsageError(f"cannot read the trained network {path} ({type(e).__name__}); "
                             "it is corrupt or not a codesign model: solve again") from None
        return cls(net, data["rho"], data["config"], problem)


def evaluated_solution(pb, V: PINNValue, rho, info: dict, what: str, name: str, nit: int) -> HJBSolution:
    """The solution of the network V at ρ: ∫ωV̂ and its ρ-gradient on ω's points, the RMS HJB
    residual on the fixed residual samples, and the exact-value errors where there is one."""
    import torch

    X, w = pb.omega_points()
    r64 = torch.tensor(rho, dtype=torch.float64, requires_grad=True)
    with torch.enable_grad():
        integral = (torch.as_tensor(w) * V.torch_value(r64, torch.as_tensor(X))).sum()
        (grad,) = torch.autograd.grad(integral, [r64])
    res = float(np.sqrt(np.mean(hjb_residual(pb, rho, V, residual_samples(pb)) ** 2)))
    ok = bool(np.isfinite(integral.item()) and np.all(np.isfinite(grad.numpy())))
    msg = f"{what}, RMS HJB residual {res:.3g} on samples of ω"
    return HJBSolution(problem=pb, rho=rho, integral_V=float(integral.item()), grad_integral_V=grad.numpy().astype(float),
                       value_function=V, residual=res, status=InnerStatus.TRAINED if ok else InnerStatus.FAILED,
                       message=msg, solver=name, nit=nit, info={**info, **exact_value_errors(pb, rho, V)})
