"""Hierarchical selection: among candidates with s_co >= psi take the highest s_phy; if none, the highest s_phy."""

from __future__ import annotations

import torch


def hierarchical_select(s_phy: torch.Tensor, s_co: torch.Tensor, psi: float) -> torch.Tensor:
    """s_phy, s_co (B, N) -> selected indices (B,)."""
    eligible = s_co >= psi  # (B, N)
    masked = torch.where(eligible, s_phy, torch.full_like(s_phy, float("-inf")))
    fallback = ~eligible.any(dim=1)
    return torch.where(fallback, s_phy.argmax(dim=1), masked.argmax(dim=1))
