"""The shared building blocks: the ReLU whose compiled backward keeps no boolean mask."""

import torch
import torch.nn.functional as F

from hamron.policy.layers import ReLU, ReLUGradFromOutput, relu


def inputs() -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(64, 33, generator=g)
    x[0, :5] = 0.0  # exact zeros: the gradient there is 0, as ReLU's
    return x


def value_and_grad(fn, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    x = x.clone().requires_grad_(True)
    g = torch.linspace(-2.0, 3.0, x.numel()).view_as(x)
    y = fn(x)
    y.backward(g)
    return y.detach(), x.grad


def test_the_grad_from_output_relu_equals_relu_forward_and_backward():
    x = inputs()
    y_ref, g_ref = value_and_grad(F.relu, x)
    assert (g_ref == 0).sum() > x.numel() // 3  # the mask takes effect
    for fn in (ReLUGradFromOutput.apply, relu, ReLU()):
        y, g = value_and_grad(fn, x)
        assert torch.equal(y, y_ref) and torch.equal(g, g_ref)


def test_compiled_relu_matches_eager_and_uses_the_grad_from_output_backward():
    x = inputs()
    y_ref, g_ref = value_and_grad(lambda t: 2.0 * F.relu(t) + t, x)
    y, g = value_and_grad(torch.compile(lambda t: 2.0 * relu(t) + t, dynamic=False), x)
    torch.testing.assert_close(y, y_ref, rtol=0, atol=0)
    torch.testing.assert_close(g, g_ref, rtol=0, atol=0)
    # Where ReLU's own backward would give 0, an infinite gradient at a zero output gives NaN
    # here (inf * 0): the one place the two differ, which shows the compiled graph used it.
    x0 = torch.zeros(4, requires_grad=True)
    torch.compile(relu, dynamic=False)(x0).backward(torch.full((4,), float("inf")))
    assert torch.isnan(x0.grad).all()
    x1 = torch.zeros(4, requires_grad=True)
    relu(x1).backward(torch.full((4,), float("inf")))  # eager: F.relu
    assert torch.equal(x1.grad, torch.zeros(4))
