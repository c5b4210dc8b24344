"""Row-wise helpers shared by the batched state dataclasses of every vehicle model.

A state dataclass whose fields are all tensors with leading dim ``num_envs`` inherits
:class:`BatchedRows` to get ``clone``, ``to``, ``where`` (row select), ``index`` and the in-place
``assign`` used by same-step autoreset.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch


class BatchedRows:
    """Row-wise helpers shared by the batched state dataclasses (all fields ``(N, k)``)."""

    def _map(self, fn) -> Any:
        return type(self)(**{f.name: fn(getattr(self, f.name)) for f in dataclasses.fields(self)})

    @property
    def num_envs(self) -> int:
        return getattr(self, dataclasses.fields(self)[0].name).shape[0]

    def clone(self):
        """A deep copy."""
        return self._map(torch.clone)

    def to(self, device: str | torch.device):
        """A copy on ``device``."""
        return self._map(lambda t: t.to(device))

    def where(self, mask: torch.Tensor, other):
        """Rows of ``other`` where ``mask`` (bool, ``(N,)``) is true, rows of ``self`` elsewhere."""
        m = mask.unsqueeze(-1)
        return type(self)(
            **{
                f.name: torch.where(m, getattr(other, f.name), getattr(self, f.name))
                for f in dataclasses.fields(self)
            }
        )

    def index(self, idx: torch.Tensor | slice):
        """The rows selected by ``idx`` (bool mask, integer indices or a slice)."""
        return self._map(lambda t: t[idx])

    def assign(self, idx: torch.Tensor | slice, other) -> None:
        """In place: ``self[idx] = other`` row-wise (``other`` has the selected number of rows)."""
        for f in dataclasses.fields(self):
            getattr(self, f.name)[idx] = getattr(other, f.name)


def components_contiguous(t: torch.Tensor) -> torch.Tensor:
    """The same ``(N, k)`` values stored component by component (a view of a ``(k, N)``
    tensor; no copy if ``t`` is already stored so).

    For compiled physics in the per-component form: inductor vectorises a loop over N only
    where every load is contiguous along N, and from row-major ``(N, k)`` storage each
    component is a stride-k load, so the compiled kernels fall back to scalar code (measured at
    4096 envs: the quadrotor agent step 3.0 ms from row-major inputs, 0.8 ms from these).
    """
    return t.T.contiguous().T


def stack_components(components: tuple[torch.Tensor, ...], like: torch.Tensor) -> torch.Tensor:
    """``(N, k)`` from ``k`` components ``(N,)``, stored as ``like`` is: component by component
    when ``like`` is (see :func:`components_contiguous`), so that a compiled step fed its own
    outputs needs no copies; row-major otherwise."""
    if like.dim() == 2 and like.shape[0] > 1 and like.stride(0) == 1:
        return torch.stack(components, dim=0).T
    return torch.stack(components, dim=-1)
