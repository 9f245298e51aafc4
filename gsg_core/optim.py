"""Selective Adam: Adam that only moves the Gaussians a step actually rendered.

Plain Adam keeps moving a parameter whose gradient is zero (its first moment decays but is not
zero), so when the optimisation cycles through views, Gaussians outside the current view drift on
stale momentum. Mapping cycles through the current frame and several keyframes, and the final
refinement through all of them, so each Gaussian sees a gradient in only some of the steps. This
optimiser updates the moments and the values of a row (one Gaussian) only in steps where that row
has a non-zero gradient in any of its parameters, with per-row bias correction (the row's own
step count), the rule of "selective" / "sparse" Adam used by 3DGS implementations.

On CPU tensors the update is one fused numba loop per tensor (torch's elementwise ops over
600k x 13 values took ~65 ms a step, the loop a few); other devices use torch indexing.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gsg_core.errors import ShapeError

try:  # numba is a core dependency (the cpu renderer); the torch path covers its absence
    from numba import njit, prange
except ImportError:  # pragma: no cover - exercised only without numba
    njit = None


if njit is not None:

    @njit(cache=True, parallel=True)
    def _seen_rows(grad: np.ndarray, seen: np.ndarray) -> None:  # pragma: no cover - numba
        for i in prange(grad.shape[0]):
            for c in range(grad.shape[1]):
                if grad[i, c] != 0.0:
                    seen[i] = True
                    break

    @njit(cache=True, parallel=True)
    def _bias_terms(seen, steps, b1, b2, c1, c2):  # pragma: no cover - numba
        for i in prange(steps.shape[0]):
            if seen[i]:
                steps[i] += 1.0
                c1[i] = 1.0 - b1 ** steps[i]
                c2[i] = 1.0 - b2 ** steps[i]

    @njit(cache=True, parallel=True)
    def _adam_rows(p, g, m, v, seen, c1s, c2s, lr, b1, b2, eps):  # pragma: no cover - numba
        for i in prange(p.shape[0]):
            if not seen[i]:
                continue
            c1 = c1s[i]
            c2 = c2s[i]
            for c in range(p.shape[1]):
                gi = g[i, c]
                mi = b1 * m[i, c] + (1.0 - b1) * gi
                vi = b2 * v[i, c] + (1.0 - b2) * gi * gi
                m[i, c] = mi
                v[i, c] = vi
                p[i, c] -= lr * (mi / c1) / (math.sqrt(vi / c2) + eps)


class SelectiveAdam:
    """Adam over ``params`` (tensors [N, ...] sharing N rows) with per-row visibility.

    lrs: one learning rate per tensor; betas, eps: as torch.optim.Adam.
    """

    def __init__(
        self,
        params: list[torch.Tensor],
        lrs: list[float],
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-15,
    ) -> None:
        if len(params) != len(lrs) or not params:
            raise ShapeError("SelectiveAdam: one learning rate per parameter tensor is needed")
        n = params[0].shape[0]
        if any(p.shape[0] != n for p in params):
            raise ShapeError("SelectiveAdam: every parameter tensor must have the same rows")
        self.params, self.lrs = params, lrs
        self.b1, self.b2 = betas
        self.eps = eps
        self.m = [torch.zeros_like(p) for p in params]
        self.v = [torch.zeros_like(p) for p in params]
        self.steps = torch.zeros(n, dtype=torch.float32, device=params[0].device)
        self._fused = njit is not None and all(
            p.device.type == "cpu" and p.dtype == torch.float32 and p.is_contiguous()
            for p in params
        )

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> torch.Tensor:
        """One update of the rows with a gradient; returns that [N] bool row mask."""
        n = self.steps.shape[0]
        grads = [None if p.grad is None else p.grad.reshape(n, -1) for p in self.params]
        if self._fused:
            return self._step_fused(grads)
        seen = torch.zeros(n, dtype=torch.bool, device=self.steps.device)
        for g in grads:
            if g is not None:
                seen |= (g != 0).any(dim=1)
        idx = seen.nonzero()[:, 0]
        if len(idx) == 0:
            return seen
        self.steps[idx] += 1
        t = self.steps[idx][:, None]
        c1, c2 = 1 - self.b1**t, 1 - self.b2**t
        for p, g, m, v, lr in zip(self.params, grads, self.m, self.v, self.lrs, strict=True):
            if g is None:
                continue
            p2, m2, v2, gi = p.view(n, -1), m.view(n, -1), v.view(n, -1), g[idx]
            mi = m2[idx] * self.b1 + (1 - self.b1) * gi
            vi = v2[idx] * self.b2 + (1 - self.b2) * gi * gi
            m2[idx], v2[idx] = mi, vi
            p2[idx] -= lr * (mi / c1) / ((vi / c2).sqrt() + self.eps)
        return seen

    def _step_fused(self, grads: list[torch.Tensor | None]) -> torch.Tensor:
        n = self.steps.shape[0]
        seen = np.zeros(n, dtype=np.bool_)
        for g in grads:
            if g is not None:
                _seen_rows(np.ascontiguousarray(g.numpy()), seen)
        c1 = np.ones(n, np.float32)
        c2 = np.ones(n, np.float32)
        _bias_terms(seen, self.steps.numpy(), self.b1, self.b2, c1, c2)
        for p, g, m, v, lr in zip(self.params, grads, self.m, self.v, self.lrs, strict=True):
            if g is None:
                continue
            _adam_rows(p.detach().view(n, -1).numpy(), np.ascontiguousarray(g.numpy()),
                       m.view(n, -1).numpy(), v.view(n, -1).numpy(), seen, c1, c2,
                       float(lr), self.b1, self.b2, self.eps)  # fmt: skip
        return torch.from_numpy(seen)
