"""The training run's Adam (codesign/hjb/pinn/adam.py) against torch.optim.Adam, and that a
run no longer imports torch._dynamo (1.3 s of every run)."""

import subprocess
import sys

import pytest
import torch

from codesign.hjb.pinn.adam import Adam


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_same_steps_as_torch_adam(dtype):
    """50 steps on a cubic, a rate changed half way and a second-moment decay of 0.99 (ρ's):
    the same iterates to rounding (float32 2e-6, float64 1e-13 relative)."""
    torch.manual_seed(0)
    mine = [torch.randn(5, 3, dtype=dtype, requires_grad=True), torch.randn(3, dtype=dtype, requires_grad=True)]
    ref = [t.detach().clone().requires_grad_(True) for t in mine]
    opts = (Adam(mine, lr=1e-2, betas=(0.9, 0.99)), torch.optim.Adam(ref, lr=1e-2, betas=(0.9, 0.99)))
    for k in range(50):
        for ps, opt in zip((mine, ref), opts):
            grads = torch.autograd.grad(sum((t ** 3).sum() for t in ps), ps)
            opt.zero_grad(set_to_none=True)
            for t, g in zip(ps, grads):
                t.grad = g
            if k == 25:
                opt.param_groups[0]["lr"] = 3e-3
            opt.step()
    tol = 2e-6 if dtype == torch.float32 else 1e-13
    for a, b in zip(mine, ref):
        torch.testing.assert_close(a, b, rtol=tol, atol=tol)


def test_state_round_trips():
    p = [torch.ones(3, requires_grad=True)]
    opt = Adam(p, lr=0.1)
    p[0].grad = torch.tensor([1.0, -2.0, 3.0])
    opt.step()
    again = Adam([p[0].detach().clone().requires_grad_(True)], lr=0.5)
    again.load_state_dict(opt.state_dict())
    assert again.step_count == 1 and again.param_groups[0]["lr"] == 0.1
    torch.testing.assert_close(again.v[0], opt.v[0])
    with pytest.raises(ValueError, match="state for 1 tensors, this optimiser has 2"):
        Adam([torch.zeros(1), torch.zeros(1)], lr=1.0).load_state_dict(opt.state_dict())


def test_a_training_run_does_not_import_the_compiler():
    """Algorithm 1 on planar imports no torch._dynamo (1.3 s). The L-BFGS finish, which does
    (torch.optim), is turned off: this 20-epoch network would be refined."""
    code = ("import sys; from codesign.loading import load_problem; from codesign.hjb import PINNSolver; "
            "from codesign.outer import solve_simultaneous; pb = load_problem('planar')[0]; "
            "solve_simultaneous(pb, PINNSolver(epochs=20, design={'warmup': 5}, stop={'enabled': False}, "
            "inner={'finish_iterations': 0}, runtime={'progress': False}), check=None, "
            "polish=None); print('torch._dynamo' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False"
