"""The background bank ``B = {beta_j}``: a FIFO of unit features from off-object pixels (paper Eq. 9)."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class BackgroundBank(nn.Module):
    """FIFO of ``size`` unit background features ``bank [size, dim]``, oldest entries replaced first.

    Starts with random unit vectors (nearly orthogonal to everything in d = 128), which the first
    ``size / per_image`` images replace.
    """

    def __init__(self, size: int, dim: int, generator: torch.Generator | None = None):
        super().__init__()
        if size < 1 or dim < 1:
            raise ValueError(f"background bank: expected size >= 1 and dim >= 1, got {size}, {dim}")
        self.register_buffer("bank", F.normalize(torch.randn(size, dim, generator=generator), dim=-1))
        self.register_buffer("pointer", torch.zeros((), dtype=torch.int64))

    @torch.no_grad()
    def push(self, features: Tensor) -> None:
        """Append unit features [n, dim] (detached), overwriting the oldest entries."""
        if features.dim() != 2 or features.shape[1] != self.bank.shape[1]:
            raise ValueError(f"background features: expected [n, {self.bank.shape[1]}], got {tuple(features.shape)}")
        K = self.bank.shape[0]
        features = features[-K:]  # more than the bank holds: only the newest survive
        n = features.shape[0]
        idx = (int(self.pointer) + torch.arange(n, device=self.bank.device)) % K
        self.bank[idx] = F.normalize(features.detach().to(self.bank), dim=-1)
        self.pointer.fill_((int(self.pointer) + n) % K)
