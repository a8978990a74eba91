"""Selection.  Hierarchical: among candidates with s_co >= psi take the highest s_phy; if none, the highest
s_phy.  With a user command: the ``k`` candidates that best match the command (highest s_co) are eligible and
the highest s_phy among them wins.  Both are an order over the candidates (``preference``: eligible first, by
s_phy); the optional safety check walks the first ``safety_top_k`` of that order and takes the first whose
imagined hazard is below a threshold, so that neither psi nor a command can pick an imagined collision.  With a
command and the check on, the command's choice must also not be imagined to collide more than the choice of the
plan made without it, nor (``command_in_view``) leave the imagined window further than it (``command_choice``);
where none of its candidates passes, the command is declined."""

from __future__ import annotations

from typing import Optional

import torch


def preference(s_phy: torch.Tensor, eligible: torch.Tensor) -> torch.Tensor:
    """A score (B, N) whose order is the selection's: eligible candidates first, each group by s_phy (in [0, 1])."""
    return s_phy + 2.0 * eligible.to(s_phy.dtype)


def threshold_eligible(s_co: torch.Tensor, psi: float) -> torch.Tensor:
    """Candidates (B, N) with s_co >= psi."""
    return s_co >= psi


def command_matches(s_co: torch.Tensor, k: int) -> torch.Tensor:
    """The k candidates (B, k) of highest s_co: a command's matches."""
    return s_co.topk(min(k, s_co.shape[1]), dim=1).indices


def command_eligible(s_co: torch.Tensor, k: int) -> torch.Tensor:
    """The top-k candidates (B, N) by s_co (bool)."""
    return torch.zeros_like(s_co, dtype=torch.bool).scatter(1, command_matches(s_co, k), True)


def hierarchical_select(s_phy: torch.Tensor, s_co: torch.Tensor, psi: float) -> torch.Tensor:
    """s_phy, s_co (B, N) -> selected indices (B,)."""
    return preference(s_phy, threshold_eligible(s_co, psi)).argmax(dim=1)


def first_safe_position(hazard: torch.Tensor, threshold: float, margin: float = 0.0) -> torch.Tensor:
    """hazard (B, k) of candidates in preference order -> the position (B,) of the first whose hazard is below
    ``threshold``; where none is, of the least hazardous one if its hazard is below the first's by more than
    ``margin``, else 0 (the order's first)."""
    safe = hazard < threshold
    lowest, least = hazard.min(dim=1)  # (B,), (B,): the first of equal minima, as argmin
    clearly = lowest < hazard[:, 0] - margin
    fallback = torch.where(clearly, least, torch.zeros_like(least))
    return torch.where(safe.any(dim=1), safe.float().argmax(dim=1), fallback)


def first_safe(order: torch.Tensor, hazard: torch.Tensor, threshold: float, margin: float = 0.0) -> torch.Tensor:
    """order (B, k) candidate indices in preference order, hazard (B, k) -> the first candidate (B,) whose hazard
    is below ``threshold``; where none is, the least hazardous one if clearly so (``first_safe_position``)."""
    return order.gather(1, first_safe_position(hazard, threshold, margin)[:, None])[:, 0]


def command_choice(
    order: torch.Tensor,
    hazard: torch.Tensor,
    collision: torch.Tensor,
    reference: torch.Tensor,
    reference_collision: torch.Tensor,
    margin: float,
    allowed: Optional[torch.Tensor] = None,
):
    """order (B, k) the command's eligible candidates in preference order, their imagined hazard and collision
    scores (B, k); the choice without the command (B,) and its collision score (B,) -> the first eligible
    candidate (B,) that is imagined safe (hazard < 1), collides at most ``margin`` more than the reference and,
    with ``allowed`` (B, k), is allowed (``command_in_view``, ``command_relative``), and whether the command was
    declined (B,) (none passed: the reference is kept)."""
    ok = (hazard < 1.0) & (collision <= reference_collision[:, None] + margin)  # (B, k)
    if allowed is not None:
        ok = ok & allowed
    declined = ~ok.any(dim=1)
    first = order.gather(1, ok.float().argmax(dim=1, keepdim=True))[:, 0]
    return torch.where(declined, reference, first), declined


def shortlist(pre: torch.Tensor, m: int, keep: Optional[torch.Tensor] = None) -> torch.Tensor:
    """The world model's shortlist (``wm_candidates``): pre-scores (B, N), ``m`` and candidates ``keep`` (B, j) that
    must be in it -> candidate indices (B, min(N, m + j)): ``keep`` first, then the highest pre-scores."""
    key = pre.detach().float()
    j = 0
    if keep is not None:
        key = key.scatter(1, keep, float("inf"))
        j = keep.shape[1]
    return key.topk(min(pre.shape[1], m + j), dim=1).indices


def spread_over_candidates(values: torch.Tensor, rolled: torch.Tensor, n: int) -> torch.Tensor:
    """Scores (B, R) of the shortlist ``rolled`` (B, R) as scores (B, n) over every candidate, -inf outside it (a
    softmax gives those 0)."""
    return values.new_full((values.shape[0], n), float("-inf")).scatter(1, rolled, values)


def shortlisted_only(s_co: torch.Tensor, rolled: Optional[torch.Tensor]) -> torch.Tensor:
    """s_co (B, N) with the candidates outside the shortlist ``rolled`` (B, R) at -inf, so that neither psi nor a
    command makes them eligible (they have no rollout, and s_phy = 0); unchanged without a shortlist."""
    if rolled is None:
        return s_co
    inside = torch.zeros_like(s_co, dtype=torch.bool).scatter(1, rolled, True)
    return s_co.masked_fill(~inside, float("-inf"))
