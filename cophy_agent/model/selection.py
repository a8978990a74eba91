"""Selection.  Hierarchical: among candidates with s_co >= psi take the highest s_phy; if none, the highest
s_phy.  With a user command: the ``k`` candidates that best match the command (highest s_co) are eligible and
the highest s_phy among them wins, so the world model's physical score still vetoes unsafe ones."""

from __future__ import annotations

import torch


def hierarchical_select(s_phy: torch.Tensor, s_co: torch.Tensor, psi: float) -> torch.Tensor:
    """s_phy, s_co (B, N) -> selected indices (B,)."""
    eligible = s_co >= psi  # (B, N)
    masked = torch.where(eligible, s_phy, torch.full_like(s_phy, float("-inf")))
    fallback = ~eligible.any(dim=1)
    return torch.where(fallback, s_phy.argmax(dim=1), masked.argmax(dim=1))


def command_select(s_phy: torch.Tensor, s_co: torch.Tensor, k: int) -> torch.Tensor:
    """s_phy, s_co (B, N) -> indices (B,): argmax s_phy among the top-k candidates by s_co."""
    k = min(k, s_co.shape[1])
    top = s_co.topk(k, dim=1).indices  # (B, k)
    return top.gather(1, s_phy.gather(1, top).argmax(dim=1, keepdim=True))[:, 0]
