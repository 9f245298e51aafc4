"""SelectiveAdam against torch.optim.Adam, and its row selection."""

from __future__ import annotations

import pytest
import torch

from gsg_core.errors import ShapeError
from gsg_core.mapping.optim import SelectiveAdam


def _params(seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(50, 3, generator=g).requires_grad_(True),
            torch.randn(50, generator=g).requires_grad_(True)]  # fmt: skip


def _loss(ps: list[torch.Tensor], rows: slice = slice(None)) -> torch.Tensor:
    return (ps[0][rows] ** 2).sum() + (ps[1][rows] ** 3).sum()


@pytest.mark.parametrize("fused", [True, False])
def test_equals_adam_when_every_row_has_a_gradient(fused: bool) -> None:
    a, b = _params(), _params()
    ref = torch.optim.Adam([{"params": [a[0]], "lr": 0.01}, {"params": [a[1]], "lr": 0.05}],
                           eps=1e-15)  # fmt: skip
    opt = SelectiveAdam(b, [0.01, 0.05])
    opt._fused = opt._fused and fused
    for _ in range(7):
        ref.zero_grad()
        _loss(a).backward()
        ref.step()
        opt.zero_grad()
        _loss(b).backward()
        assert bool(opt.step().all())
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("fused", [True, False])
def test_rows_without_gradient_do_not_move(fused: bool) -> None:
    ps = _params()
    opt = SelectiveAdam(ps, [0.1, 0.1])
    opt._fused = opt._fused and fused
    opt.zero_grad()
    _loss(ps).backward()  # every row gets momentum
    opt.step()
    frozen = [p[25:].detach().clone() for p in ps]
    for _ in range(3):  # then only rows 0..24 have gradients
        opt.zero_grad()
        _loss(ps, slice(0, 25)).backward()
        seen = opt.step()
        assert bool(seen[:25].all()) and not bool(seen[25:].any())
    for p, f in zip(ps, frozen, strict=True):
        assert torch.equal(p[25:].detach(), f)  # plain Adam would keep moving them
    assert opt.steps[:25].eq(4).all() and opt.steps[25:].eq(1).all()


def test_fused_and_torch_paths_agree() -> None:
    a, b = _params(1), _params(1)
    oa, ob = SelectiveAdam(a, [0.02, 0.03]), SelectiveAdam(b, [0.02, 0.03])
    ob._fused = False
    for k in range(5):
        for ps, o in ((a, oa), (b, ob)):
            o.zero_grad()
            _loss(ps, slice(k * 5, 50 - k * 3)).backward()
            o.step()
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-5)


def test_rejects_mismatched_rows() -> None:
    with pytest.raises(ShapeError, match="same rows"):
        SelectiveAdam([torch.zeros(3, 1), torch.zeros(4)], [0.1, 0.1])
    with pytest.raises(ShapeError, match="one learning rate"):
        SelectiveAdam([torch.zeros(3)], [0.1, 0.2])
