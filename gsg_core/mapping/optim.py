"""Selective Adam: Adam that only moves the Gaussians a step actually rendered.

Plain Adam keeps moving a parameter whose gradient is zero (its first moment decays but is not
zero), so when the optimisation cycles through views, Gaussians outside the current view drift on
stale momentum. Mapping cycles through the current frame and several keyframes, and the final
refinement through all of them, so each Gaussian sees a gradient in only some of the steps. This
optimiser updates the moments and the values of a row (one Gaussian) only in steps where that row
has a non-zero gradient in any of its parameters, with per-row bias correction (the row's own
step count), the rule of "selective" / "sparse" Adam used by 3DGS implementations.

On CPU tensors the update is one numba loop over the rows for all tensors together (torch's
elementwise ops over 600k x 13 values took ~65 ms a step; at 700k rows with 150k seen, a loop
per tensor took 27 ms, the single loop 15 ms); other devices use torch indexing.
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
    def _selective_adam_step(
        ps, gs, ms, vs, has_grad, lrs, steps, pw1, pw2, b1, b2, eps, seen
    ):  # pragma: no cover - numba
        """One step over every row: a row is seen if any of its gradients is non-zero; a seen row
        counts a step and moves in every tensor that has a gradient. ps, gs, ms, vs: tuples of
        [N, w_k] float32 arrays (a tensor without a gradient has has_grad[k] False); pw1, pw2
        [N] float64: b1 and b2 to the power of the row's step count (kept, not recomputed)."""
        for i in prange(steps.shape[0]):
            hit = False
            for k in range(len(gs)):
                if has_grad[k]:
                    g = gs[k]
                    for c in range(g.shape[1]):
                        if g[i, c] != 0.0:
                            hit = True
                            break
                if hit:
                    break
            seen[i] = hit
            if not hit:
                continue
            steps[i] += 1.0
            pw1[i] *= b1
            pw2[i] *= b2
            # lr m/c1 / (sqrt(v/c2) + eps) = (lr/c1) m / (sqrt(v) / sqrt(c2) + eps)
            inv_sc2 = 1.0 / math.sqrt(1.0 - pw2[i])
            for k in range(len(ps)):
                if not has_grad[k]:
                    continue
                p, g, m, v = ps[k], gs[k], ms[k], vs[k]
                a = lrs[k] / (1.0 - pw1[i])
                for c in range(p.shape[1]):
                    gi = g[i, c]
                    mi = b1 * m[i, c] + (1.0 - b1) * gi
                    vi = b2 * v[i, c] + (1.0 - b2) * gi * gi
                    m[i, c] = mi
                    v[i, c] = vi
                    p[i, c] -= a * mi / (math.sqrt(vi) * inv_sc2 + eps)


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
        self._pw1 = np.ones(n, np.float64)  # beta1 ** steps, beta2 ** steps (the fused path)
        self._pw2 = np.ones(n, np.float64)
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
        if all(g is None for g in grads):
            return torch.from_numpy(seen)
        spare = np.zeros((1, 1), np.float32)  # stands in for a missing gradient (never read)
        rows = tuple(p.detach().view(n, -1).numpy() for p in self.params)
        gs = tuple(spare if g is None else np.ascontiguousarray(g.numpy()) for g in grads)
        ms = tuple(m.view(n, -1).numpy() for m in self.m)
        vs = tuple(v.view(n, -1).numpy() for v in self.v)
        has = np.array([g is not None for g in grads], np.bool_)
        lrs = np.array(self.lrs, np.float64)
        _selective_adam_step(rows, gs, ms, vs, has, lrs, self.steps.numpy(), self._pw1,
                             self._pw2, self.b1, self.b2, self.eps, seen)  # fmt: skip
        return torch.from_numpy(seen)
