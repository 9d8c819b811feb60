"""Flat parameters and the Adam over them: the same math as torch's, in fewer kernels."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from navrl.errors import NavrlError
from navrl.learners.optim import Adam, FlatParameters


def net(seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(5, 16), nn.ReLU(), nn.Linear(16, 3))


def loss_of(module: nn.Module, k: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(k)
    x, y = torch.randn(32, 5, generator=g), torch.randn(32, 3, generator=g)
    return (module(x) - y).square().mean()


def test_parameters_and_gradients_are_views_of_the_flat_buffers():
    module = net()
    before = [p.detach().clone() for p in module.parameters()]
    flat = FlatParameters([module])
    assert flat.data.numel() == sum(p.numel() for p in before)
    for p, b in zip(module.parameters(), before, strict=True):
        assert torch.equal(p, b)  # values kept
    flat.zero_grad()
    loss_of(module, 0).backward()
    reference = copy.deepcopy(net())
    loss_of(reference, 0).backward()
    expected = torch.cat([p.grad.reshape(-1) for p in reference.parameters()])
    torch.testing.assert_close(flat.grad, expected)  # backward accumulated into the buffer in place
    with torch.no_grad():
        next(module.parameters()).fill_(2.0)
    assert flat.data[0] == 2.0  # writes go through to the buffer
    module.load_state_dict(reference.state_dict())
    torch.testing.assert_close(flat.data, torch.cat([p.reshape(-1) for p in reference.parameters()]))


def test_adam_matches_torch_adam_and_clipping_matches_torch_clipping():
    ours, theirs = net(), net()
    flat = FlatParameters([ours])
    adam = Adam(flat, lr=1e-2)
    torch_adam = torch.optim.Adam(theirs.parameters(), lr=1e-2)
    for k in range(20):
        flat.zero_grad()
        torch_adam.zero_grad()
        loss_of(ours, k).backward()
        loss_of(theirs, k).backward()
        norm = flat.clip_grad_norm_(0.5)
        torch_norm = nn.utils.clip_grad_norm_(theirs.parameters(), 0.5)
        torch.testing.assert_close(norm, torch_norm)
        adam.step()
        torch_adam.step()
    for p, q in zip(ours.parameters(), theirs.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


def test_adam_continues_from_its_own_state_and_from_a_torch_adam_state():
    module, twin = net(), net()
    flat = FlatParameters([module])
    adam = Adam(flat, lr=1e-2)
    torch_adam = torch.optim.Adam(twin.parameters(), lr=1e-2)
    for k in range(5):
        flat.zero_grad()
        torch_adam.zero_grad()
        loss_of(module, k).backward()
        loss_of(twin, k).backward()
        adam.step()
        torch_adam.step()
    from_ours, from_torch = net(1), net(1)
    flat_ours, flat_torch = FlatParameters([from_ours]), FlatParameters([from_torch])
    resumed_ours, resumed_torch = Adam(flat_ours, lr=1e-2), Adam(flat_torch, lr=1e-2)
    from_ours.load_state_dict(module.state_dict())
    resumed_ours.load_state_dict(adam.state_dict())
    from_torch.load_state_dict(twin.state_dict())
    resumed_torch.load_state_dict(torch_adam.state_dict())  # a navrl 0.1 checkpoint holds this
    assert resumed_torch.steps == 5
    for k in range(5, 10):
        for f, m, a in ((flat, module, adam), (flat_ours, from_ours, resumed_ours)):
            f.zero_grad()
            loss_of(m, k).backward()
            a.step()
        flat_torch.zero_grad()
        loss_of(from_torch, k).backward()
        resumed_torch.step()
    assert torch.equal(flat_ours.data, flat.data)
    torch.testing.assert_close(flat_torch.data, flat.data, rtol=1e-5, atol=1e-6)


def test_adam_refuses_a_state_of_other_parameters():
    adam = Adam(FlatParameters([net()]), lr=1e-3)
    other = Adam(FlatParameters([nn.Linear(2, 2)]), lr=1e-3)
    with pytest.raises(NavrlError, match="parameters"):
        adam.load_state_dict(other.state_dict())
    with pytest.raises(NavrlError, match="neither"):
        adam.load_state_dict({"something": 1})


def test_polyak_averaging_and_copy():
    online, target = net(0), net(1)
    a, b = FlatParameters([online]), FlatParameters([target])
    expected = 0.75 * b.data + 0.25 * a.data
    b.lerp_(a, 0.25)
    torch.testing.assert_close(b.data, expected)
    b.copy_(a)
    for p, q in zip(online.parameters(), target.parameters(), strict=True):
        assert torch.equal(p, q)
