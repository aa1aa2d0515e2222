"""A trained network's controller as one ONNX graph (the optional extra ``[onnx]``).

x ↦ (u, V) in float32, one state per call (input ``x`` of shape (1, n_aug), as a controller
runs; a problem's own functions may fix their batch size when traced, so the graph's is fixed
at 1): the network's value and its input gradient by the written-out reverse pass
(:meth:`ValueNetwork.value_and_input_gradient`, plain tensor operations, so the graph needs no
automatic differentiation), then the problem's own torch control law (saturation included),
traced by ``torch.onnx.export`` and checked with onnxruntime.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import UsageError

__all__ = ["write_onnx", "load_onnx", "ONNX_OPSET"]

#: The ONNX operator set the graph is written in.
ONNX_OPSET = 17


def write_onnx(problem, value_function, rho, folder: Path, name: str) -> Path:
    """``name.onnx`` with input ``x`` (1, n_aug) and outputs ``u`` (1, m), ``V`` (1,)."""
    import torch

    from ..hjb.pinn.value import PINNValue

    if not isinstance(value_function, PINNValue):
        raise UsageError("ONNX export is for a trained network (the PINN); export a Riccati or Galerkin "
                         "solution as casadi or c")
    if value_function._M_moves:
        raise UsageError("ONNX export of a network whose exit cost M depends on x is not supported yet; "
                         "export it as casadi or c")
    module = _Controller(problem, value_function, rho).to(torch.float32)
    path = folder / f"{name}.onnx"
    x = torch.as_tensor(problem.sample(np.random.default_rng(0), 1), dtype=torch.float32)
    # The tracer warns of every constant it records (the design, the problem's parameters) and
    # of the legacy exporter; the graph is checked numerically against the library after export.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(module, (x,), str(path), input_names=["x"], output_names=["u", "V"],
                          opset_version=ONNX_OPSET, dynamo=False)
    return path


def load_onnx(path: Path):
    """``evaluate(X) -> (U, V)`` through onnxruntime (float32 in, float64 out)."""
    try:
        import onnxruntime
    except ImportError:
        raise UsageError("checking an ONNX export needs onnxruntime: pip install -e \".[onnx]\"") from None
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    def evaluate(X):
        rows = [session.run(None, {"x": np.asarray(x, np.float32).reshape(1, -1)}) for x in np.asarray(X)]
        U = np.array([np.asarray(u, float).reshape(-1) for u, _ in rows])
        return U.reshape(len(X), -1), np.array([float(np.asarray(v).reshape(-1)[0]) for _, v in rows])
    return evaluate


def _controller_module(problem, value_function, rho):
    import torch
    from torch import nn

    class Controller(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = value_function.net
            self.register_buffer("rho", torch.as_tensor(np.asarray(rho, float)))

        def forward(self, x):
            tp = problem.torch(dtype=x.dtype)
            rho = self.rho.to(x.dtype)
            V, dV = self.net.value_and_input_gradient(rho, x)
            if self.net.output == "ball_bubble":
                V = V + tp.terminal_cost(x, rho.expand(x.shape[0], -1))
            _, g, _ = tp.drift_input_cost(x, rho)
            return tp.feedback(g, dV[:, : problem.n], tp.control_limit(rho)), V

    return Controller()


def _Controller(problem, value_function, rho):
    import copy

    vf = copy.copy(value_function)
    vf.net = copy.deepcopy(value_function.net)
    return _controller_module(problem, vf, rho)
