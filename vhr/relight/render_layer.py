"""The differentiable relighting renderer at the end of the decoder (seed eq. 5.3, 5.2.2).

    I_relit(x, y) = sum_i R_xy(i) L(i)                                   (eq. 5.3)

with the predicted reflectance field R as C OLAT images and the calibrated lighting L as
C weights, one per condition (C,) or one per condition and colour channel (C, 3).

Two implementations with the same signature:

- :func:`relight_drjit`: the weighted sum written on Dr.Jit tensors
  (``dr.llvm.ad.TensorXf`` / ``TensorXf64``) inside ``@dr.wrap(source='torch',
  target='drjit')``, so Torch autograd flows through Dr.Jit's AD (the pattern by which
  Mitsuba renderers join a Torch loss);
- :func:`relight_torch`: the pure-Torch reference.

:class:`RelightRenderer` is the ``torch.nn.Module`` choosing between them.

Known limitation of ``dr.wrap`` (Dr.Jit 1.5, measured): the Dr.Jit AD graph is consumed
by the first backward pass, so a second ``backward`` through the same forward
(``retain_graph=True``) silently returns the first pass's gradient. Training does one
backward per forward; for Jacobian checks run a fresh forward per backward (this is
also why ``torch.autograd.gradcheck``, which reuses one forward, is run on the Torch
reference only, and the Dr.Jit path is checked against central differences).
"""

from __future__ import annotations

from vhr.errors import check
from vhr.relight import require_torch

torch = require_torch()

__all__ = ["relight_torch", "relight_drjit", "RelightRenderer", "BACKENDS"]

BACKENDS = ("drjit", "torch")


def _check(olat, weights, where: str):
    check(olat.ndim == 5 and olat.shape[2] == 3, where, "olat", "of shape (B, C, 3, H, W)",
          tuple(olat.shape))
    c = olat.shape[1]
    check(tuple(weights.shape) in ((c,), (c, 3)), where, "weights",
          f"of shape ({c},) or ({c}, 3)", tuple(weights.shape))


def _weights5(weights):
    """(C,) -> (1, C, 1, 1, 1); (C, 3) -> (1, C, 3, 1, 1)."""
    if weights.ndim == 1:
        return weights.reshape(1, -1, 1, 1, 1)
    return weights.reshape(1, weights.shape[0], weights.shape[1], 1, 1)


def relight_torch(olat, weights):
    """Eq. 5.3 in Torch: (B, C, 3, H, W) OLAT set, (C,) or (C, 3) weights -> (B, 3, H, W)."""
    _check(olat, weights, "relight_torch()")
    return (olat * _weights5(weights).to(olat.dtype)).sum(dim=1)


_WRAPPED = None


def _drjit_kernel():
    """Build (once) the ``dr.wrap``-ed Dr.Jit weighted sum; initializes the Dr.Jit backend."""
    global _WRAPPED
    if _WRAPPED is None:   # Dr.Jit only after vhr.backend has picked and set the variant
        import vhr.backend

        vhr.backend.init()
        import drjit as dr

        @dr.wrap(source="torch", target="drjit")
        def _weighted_sum(stack, w):
            # stack: TensorXf[64] (B, C, K, P); w: (1, C, K or 1, 1); broadcast, sum over C.
            return dr.sum(stack * w, axis=1)

        _WRAPPED = _weighted_sum
    return _WRAPPED


def relight_drjit(olat, weights):
    """Eq. 5.3 on Dr.Jit arrays through ``dr.wrap``; same contract as :func:`relight_torch`.

    float32 inputs run as ``TensorXf``, float64 as ``TensorXf64``; gradients w.r.t. both
    ``olat`` and ``weights`` come from Dr.Jit's reverse-mode AD.
    """
    _check(olat, weights, "relight_drjit()")
    b, c, k, h, w = olat.shape
    stack = olat.reshape(b, c, k, h * w).contiguous()
    wt = weights.to(olat.dtype)
    wt = (wt.reshape(1, c, 1, 1) if wt.ndim == 1 else wt.reshape(1, c, k, 1)).contiguous()
    out = _drjit_kernel()(stack, wt)
    return out.reshape(b, k, h, w)


class RelightRenderer(torch.nn.Module):
    """``forward(olat (B, C, 3, H, W), weights=None) -> (B, 3, H, W)``, eq. 5.3.

    Parameters
    ----------
    weights: the calibrated lighting, (C,) or (C, 3); stored as a buffer (or a Parameter
        with ``trainable=True``); ``forward`` may override it per call.
    backend: ``"drjit"`` (Dr.Jit through ``dr.wrap``) or ``"torch"``.
    """

    def __init__(self, weights, backend: str = "drjit", trainable: bool = False):
        super().__init__()
        check(backend in BACKENDS, "RelightRenderer()", "backend", f"one of {BACKENDS}", backend)
        w = torch.as_tensor(weights, dtype=torch.float32).clone()
        check(w.ndim in (1, 2) and (w.ndim == 1 or w.shape[1] == 3), "RelightRenderer()",
              "weights", "of shape (C,) or (C, 3)", tuple(w.shape))
        if trainable:
            self.weights = torch.nn.Parameter(w)
        else:
            self.register_buffer("weights", w)
        self.backend = backend

    def forward(self, olat, weights=None):
        w = self.weights if weights is None else weights
        fn = relight_drjit if self.backend == "drjit" else relight_torch
        return fn(olat, w)

    def extra_repr(self) -> str:
        return f"conditions={self.weights.shape[0]}, backend={self.backend!r}"
