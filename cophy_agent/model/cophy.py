"""The CoPhy model: encoder -> BE -> refiner -> world model -> decoder / physical and cognitive scores -> selection."""

from __future__ import annotations

from typing import Callable, Dict, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from cophy_agent.config import CoPhyConfig
from cophy_agent.model.agent_forecast import AgentDetector, agent_forecast, with_occupancy
from cophy_agent.model.co_moving import co_moving_clear
from cophy_agent.model.cognition import BEVTokenizer, CognitiveScorer
from cophy_agent.model.contracts import EncodedState, Plan, Selection
from cophy_agent.model.decoder import SpatialDecoder
from cophy_agent.model.encoder import BEVEncoder
from cophy_agent.model.scoring import CollisionProbe, PhysicalScoreHead, PreScoreHead
from cophy_agent.model.selection import (
    command_choice,
    command_eligible,
    command_matches,
    first_safe_position,
    preference,
    shortlist,
    shortlisted_only,
    spread_over_candidates,
    threshold_eligible,
)
from cophy_agent.model.trajectory import Refiner, TrajectoryEncoder
from cophy_agent.model.world_model import WorldModel
from cophy_agent.rl.rewards import beyond_view, collision_scores, offroad_scores


def gather_candidates(values: Optional[torch.Tensor], index: torch.Tensor) -> Optional[torch.Tensor]:
    """Per-candidate values (B, N, ...) at candidates ``index`` (B, k) -> (B, k, ...); None stays None."""
    if values is None:
        return None
    return values.gather(1, index.view(*index.shape, *([1] * (values.dim() - 2))).expand(-1, -1, *values.shape[2:]))


def rows_of(values: Dict, rows: torch.Tensor, batch: int) -> Dict:
    """A plan's or an encoded state's per-scene tensors (first dimension ``batch``) at scenes ``rows`` (b', sorted and
    distinct); the other values unchanged.  Every scene: ``values`` itself (no copy of the rollout)."""
    if rows.numel() == batch:
        return values
    return {k: v[rows] if torch.is_tensor(v) and v.dim() > 0 and v.shape[0] == batch else v for k, v in values.items()}


class CoPhyModel(nn.Module):
    """All CoPhy modules but the VLM.  ``prototypes`` (N, T, 3) is a frozen buffer (not a parameter)."""

    def __init__(self, cfg: CoPhyConfig, prototypes: torch.Tensor):
        super().__init__()
        expected = (cfg.num_prototypes, cfg.num_poses, 3)
        if tuple(prototypes.shape) != expected:
            raise ValueError(
                f"prototypes must have shape {expected} (num_prototypes, num_poses, 3), got {tuple(prototypes.shape)}"
            )
        self.cfg = cfg
        self.encoder = BEVEncoder(cfg)
        self.tokenizer = BEVTokenizer(cfg)
        self.traj_encoder = TrajectoryEncoder(cfg)
        self.refiner = Refiner(cfg)
        self.world_model = WorldModel(cfg)
        self.decoder = SpatialDecoder(cfg)
        self.physical_head = PhysicalScoreHead(cfg)
        self.cognitive_scorer = CognitiveScorer(cfg)
        self.pre_score = PreScoreHead(cfg) if cfg.shortlist_size > 0 else None
        self.agent_detector = AgentDetector(cfg) if cfg.agent_forecast else None
        self.collision_probe = None
        if cfg.collision_probe:  # a measurement: drawn from a forked RNG, every other draw stays as without it
            with torch.random.fork_rng():
                self.collision_probe = CollisionProbe(cfg, self.physical_head.feature_dim)
        self.register_buffer("prototypes", prototypes.detach().float().clone())

    def encode(self, features: Dict[str, torch.Tensor]) -> EncodedState:
        """B0 (B, L, d), status token (B, d), the raw ego status (B, 8), c_hat = BE(B0) (B, c) and the decoded
        current map (B, classes, H, W)."""
        bev, status = self.encoder(features)
        skip = self.decoder.skip_features(features)  # None without decoder_lidar_skip
        out = {} if skip is None else {"bev_skip": skip}  # (B, c, H/4, W/4), the decoder's per-scene input
        if self.agent_detector is not None:  # the forecast is made on demand (``forecast``)
            out["lidar_feature"] = features["lidar_feature"]
            if not self.training:  # in training L_det runs the detector on augmented sweeps (losses.py)
                out.update(self.agent_detector(features["lidar_feature"]))
        return {
            **out,
            "bev_tokens": bev,
            "status_token": status,
            "ego_status": features["status_feature"],
            "cognitive_vector": self.tokenizer(bev),
            "bev_semantic_map": self.decoder(bev, skip),
        }

    def refine(
        self, encoded: Dict[str, torch.Tensor], c: torch.Tensor, kinematic: Optional[torch.Tensor] = None
    ) -> torch.Tensor:
        """The N refined candidates (B, N, T, 3) from ``bev_tokens``, ``status_token`` and ``ego_status``
        (``kinematic``: T_kin (B, T, 3) when already computed, with ``refiner_kinematic_prior``)."""
        bev, status = encoded["bev_tokens"], encoded["status_token"]
        protos = self.prototypes[None].expand(bev.shape[0], -1, -1, -1)  # (B, N, T, 3)
        memory = torch.cat([bev, status[:, None]], dim=1)  # (B, G*G + 1, d)
        return self.refiner(protos, self.traj_encoder(protos), memory, c, encoded["ego_status"], kinematic)

    def kinematic_prior(self, encoded: Dict[str, torch.Tensor]) -> Optional[torch.Tensor]:
        """T_kin (B, T, 3) from ``ego_status`` with ``refiner_kinematic_prior``, else None."""
        if not self.cfg.refiner_kinematic_prior:
            return None
        return self.refiner.kinematic_trajectory(encoded["ego_status"])

    def kinematic_offset(self, scored: torch.Tensor, kinematic: Optional[torch.Tensor]) -> Optional[torch.Tensor]:
        """T_hat - T_kin (B, N, T, 3), the physical score's extra input with ``score_kinematic_offset``, else
        None.  T_kin is detached: it is trained by L_kin alone."""
        if not self.cfg.score_kinematic_offset:
            return None
        return scored - kinematic.detach()[:, None]

    def plan(
        self, encoded: EncodedState, c: torch.Tensor, keep: Optional[torch.Tensor] = None, command: bool = False
    ) -> Plan:
        """Refine the N prototypes, imagine K steps for each (with ``wm_candidates``: for the pre-score's
        shortlist, ``rolled``), score them.  c: (B, cognitive_dim).  ``keep`` (B, j): candidates the shortlist
        must hold (training: the expert-nearest prototype); ``command``: C is a user command, whose
        ``command_top_k`` matches (highest s_co) the shortlist holds too."""
        bev, status = encoded["bev_tokens"], encoded["status_token"]
        kinematic = self.kinematic_prior(encoded)  # computed once, for the refiner and for L_kin
        candidates = self.refine(encoded, c, kinematic)  # (B, N, T, 3)
        scored = candidates.detach()  # only L_traj (and GRPO's policy gradient) moves the refiner
        e0 = self.traj_encoder(scored)  # (B, N, d)
        offset = self.kinematic_offset(scored, kinematic)  # (B, N, T, 3) or None
        s_co = self.cognitive_scorer(scored, c)  # (B, N)
        out = {} if kinematic is None else {"kinematic_trajectory": kinematic}
        if self.pre_score is not None:
            out["pre_logits"], out["rolled"] = self.make_shortlist(encoded, e0, offset, s_co, keep, command)
            e0, offset = gather_candidates(e0, out["rolled"]), gather_candidates(offset, out["rolled"])
        maps, egos = self.world_model(bev, e0, c)  # (B, R, K, L, d), (B, R, K, d); R = N without a shortlist
        features = self.physical_head.features(maps, egos, status, e0, offset)  # (B, R, F)
        s_phy_logits = self.physical_head.score(features)  # (B, R)
        if self.collision_probe is not None:  # in the rollout's order, like wm_states; reads them detached
            out["collision_logits"] = self.collision_probe(features.detach())  # (B, R)
        if "rolled" in out:  # outside the shortlist: logit -inf, s_phy = 0
            s_phy_logits = spread_over_candidates(s_phy_logits, out["rolled"], s_co.shape[1])  # (B, N)
        return {
            **out,
            "candidates": candidates,
            "wm_states": maps,  # (B, R, K, L, d): B_1..B_K of every rolled-out candidate (``slots``)
            "wm_egos": egos,  # (B, R, K, d): e_1..e_K
            "s_phy_logits": s_phy_logits,
            "s_phy": F.softmax(s_phy_logits.float(), dim=-1),  # fp32 under autocast: selection compares them
            "s_co": s_co,
        }

    def make_shortlist(
        self,
        encoded: EncodedState,
        e0: torch.Tensor,
        offset: Optional[torch.Tensor],
        s_co: torch.Tensor,
        keep: Optional[torch.Tensor] = None,
        command: bool = False,
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        """The pre-score's logits (B, N) of e_0 (B, N, d) [and T_hat - T_kin] and the world model's shortlist (B, R):
        ``keep`` (B, j) and, with a command, its ``command_top_k`` matches by ``s_co`` (B, N), then the best
        ``wm_candidates`` by pre-score."""
        pre = self.pre_score(e0, encoded["status_token"], encoded["bev_tokens"], offset)  # (B, N)
        if command:
            top = command_matches(s_co, self.cfg.command_top_k)  # (B, k')
            keep = top if keep is None else torch.cat([keep, top], dim=1)
        return pre, shortlist(pre, self.cfg.wm_candidates, keep)

    @staticmethod
    def rolled(plan: Dict) -> torch.Tensor:
        """The candidates (B, R) whose rollout ``wm_states`` holds, in its order (all N without a shortlist)."""
        if "rolled" in plan:
            return plan["rolled"]
        b, n = plan["candidates"].shape[:2]
        return torch.arange(n, device=plan["candidates"].device).expand(b, n)

    def slots(self, plan: Dict, index: torch.Tensor) -> torch.Tensor:
        """Candidate indices (B,) or (B, k) -> their places in the plan's rollout (``wm_states``' second axis);
        the same indices without a shortlist.  Raises for a candidate the world model did not roll out."""
        if "rolled" not in plan:
            return index
        flat = index.reshape(index.shape[0], -1)  # (B, k)
        match = plan["rolled"][:, None, :] == flat[:, :, None]  # (B, k, R)
        if not bool(match.any(dim=2).all()):
            raise ValueError(
                f"a candidate outside the world model's shortlist (wm_candidates={self.cfg.wm_candidates}) has no "
                "imagined states: pick candidates from plan['rolled'] (CoPhyModel.rolled)"
            )
        return match.float().argmax(dim=2).reshape(index.shape)

    def decode_candidates(
        self, wm_states: torch.Tensor, index: torch.Tensor, skip: Optional[torch.Tensor] = None
    ) -> torch.Tensor:
        """Imagined maps of candidates ``index`` (B,) or (B, k) of a rollout (B, N, K, L, d) [, the scenes'
        decoder skip (B, c, h, w)] -> logits (B, K, C, H, W) or (B, k, K, C, H, W), in one decoder call."""
        steps = wm_states.shape[2]
        lead = index.shape  # (B,) or (B, k)
        rows = torch.arange(lead[0], device=index.device).view(-1, *([1] * (index.dim() - 1)))
        picked = wm_states[rows, index]  # (*lead, K, L, d)
        per_scene = picked.shape[1 : index.dim() + 1].numel()  # maps per scene: K, or k * K
        skip = None if skip is None else skip.repeat_interleave(per_scene, dim=0)  # (B * maps per scene, c, h, w)
        logits = self.decoder(picked.flatten(0, index.dim()), skip)
        return logits.unflatten(0, (*lead, steps))

    def forecast(self, encoded: Dict[str, torch.Tensor]) -> Optional[torch.Tensor]:
        """The agents' forecast occupancy (B, K, C_obs, H, W) with ``agent_forecast`` (made once per encoded
        batch and kept in ``encoded``), else None."""
        if self.agent_detector is None:
            return None
        if "agent_forecast" not in encoded:
            lidar = encoded["lidar_feature"].float()
            detected = {k: encoded[k] for k in ("agent_heat", "agent_reg") if k in encoded}
            detected = detected or self.agent_detector(lidar)
            encoded.update(agent_forecast(detected, lidar, self.cfg))
        return encoded["agent_forecast"]

    def with_forecast(self, encoded: Dict[str, torch.Tensor], probs: torch.Tensor) -> torch.Tensor:
        """Imagined probabilities (B, S, K, C, H, W) whose obstacle classes also hold the agents' forecast
        (``agent_forecast``): per class the larger of the decoded probability and the forecast's (the decoder
        draws what the LiDAR shows now, the forecast where the detected agents go; docs/results.md measures
        each alone and both).  Unchanged without ``agent_forecast``."""
        forecast = self.forecast(encoded)
        return probs if forecast is None else with_occupancy(probs, forecast, self.cfg)

    def imagined_scores(self, encoded: Dict[str, torch.Tensor], plan: Dict, index: torch.Tensor):
        """The soft collision score on the imagined maps and the soft off-road score on the decoded current map
        (``rl.rewards``) of candidates ``index`` (B, k) -> two (B, k) tensors in [0, 1]."""
        cands = plan["candidates"]
        traj = gather_candidates(cands, index).float()  # (B, k, T, 3)
        # probabilities in fp32 under autocast (the scores are compared with the safety thresholds)
        imagined = self.decode_candidates(plan["wm_states"], self.slots(plan, index), encoded.get("bev_skip"))
        future = imagined.float().softmax(dim=3)
        future = self.with_forecast(encoded, future)  # (B, k, K, C, H, W)
        current = encoded["bev_semantic_map"].float().softmax(dim=1)  # (B, C, H, W)
        return collision_scores(traj, current, future, self.cfg), offroad_scores(traj, current, self.cfg)

    def probe_probability(self, plan: Dict, index: torch.Tensor) -> Optional[torch.Tensor]:
        """The collision probe's probability (B, k) of candidates ``index`` (B, k) (``collision_probe``), else None."""
        if "collision_logits" not in plan:
            return None
        return plan["collision_logits"].float().gather(1, self.slots(plan, index)).sigmoid()

    def hazard(self, collision: torch.Tensor, offroad: torch.Tensor) -> torch.Tensor:
        """The imagined hazard of collision and off-road scores (``imagined_scores``): the larger of the two, each
        over its threshold (``safety_*_threshold``): below 1 is imagined safe."""
        cfg = self.cfg
        return torch.maximum(collision / cfg.safety_collision_threshold, offroad / cfg.safety_offroad_threshold)

    def imagined_hazard(self, encoded: Dict[str, torch.Tensor], plan: Dict, index: torch.Tensor) -> torch.Tensor:
        """The imagined hazard (B, k) of candidates ``index`` (B, k) (``hazard`` of ``imagined_scores``)."""
        return self.hazard(*self.imagined_scores(encoded, plan, index))

    def selection_order(self, plan: Dict, command: bool = False) -> torch.Tensor:
        """The selection's order over the candidates (B, N) (``selection.preference``): VLM-free, the candidates
        with s_co >= psi first; with a command (the plan's C), the ``command_top_k`` best-matching ones (highest
        s_co); each group by s_phy."""
        s_co = shortlisted_only(plan["s_co"], plan.get("rolled"))  # (B, N): -inf outside the shortlist
        if command:
            eligible = command_eligible(s_co, self.cfg.command_top_k)
        else:
            eligible = threshold_eligible(s_co, self.cfg.selection_threshold)
        return preference(plan["s_phy"], eligible)

    def select(
        self,
        encoded: EncodedState,
        plan: Plan,
        command: bool = False,
        reference: Optional[Tuple[torch.Tensor, torch.Tensor]] = None,
        command_check: Optional[Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = None,
    ) -> Tuple[torch.Tensor, Selection]:
        """The selected candidate (B,) of a plan and a dict of what the safety check saw (``safety_top_k`` > 0).

        Without a command: ``safety_hazard`` (B, k), the imagined hazard of the first k of the selection order,
        whose first imagined-safe one (else the least hazardous) is the choice, and ``selected_collision`` (B,),
        its imagined collision score.  With a command (``plan`` made under the command's C), ``reference`` is the
        plain plan's choice (its trajectory (B, T, 3) and ``selected_collision`` (B,), from this method on the
        plan without the command): the command takes the first of its ``command_top_k`` matches that is imagined
        safe, collides at most ``command_safety_margin`` more than that choice, (``command_in_view``) leaves
        the BEV window no further and (``command_check``, with ``command_relative``: candidates (B, k, T, 3) and
        the reference (B, 1, T, 3) -> bool (B, k)) does what the command asks relative to that choice and
        (``command_co_moving``) does not put the ego on what moves beside it relative to that choice;
        ``command_declined`` (B,) where none does, whose index is then -1 (the plain
        choice stands: ``forward``).  The reference is the plain plan's, not this plan's order without the
        command: the command's C also moves every candidate (the refiner reads C), so that order's choice is
        itself commanded (docs/results.md, "Commands judged against the plan without them").  Both walks decode a
        candidate's imagined maps only while its scene has no choice yet (``walk``): ``safety_hazard`` is NaN
        past a scene's first safe one."""
        if self.cfg.safety_top_k <= 0:
            return self.selection_order(plan, command).argmax(dim=1), {}
        n = plan["s_phy"].shape[1]
        if not command:
            top = self.selection_order(plan).topk(min(self.cfg.safety_top_k, n), dim=1).indices  # (B, k)
            collision, offroad = self.walk(encoded, plan, top, lambda rows, pos, c, o: self.hazard(c, o) < 1.0)
            hazard = self.hazard(collision, offroad)  # (B, k), NaN where not scored
            first = first_safe_position(hazard.nan_to_num(nan=float("inf")), 1.0, self.cfg.safety_fallback_margin)
            first = first[:, None]  # (B, 1): the choice's position in the order
            extra: Selection = {"safety_hazard": hazard, "selected_collision": collision.gather(1, first)[:, 0]}
            return top.gather(1, first)[:, 0], extra
        if reference is None:
            raise ValueError(
                "select(command=True) judges the command's choice against the plain plan's: pass reference=("
                "trajectory (B, T, 3), selected_collision (B,)) of select() on the plan without the command"
            )
        reference_traj, reference_collision = reference
        # the command's eligible candidates in its order (by s_phy)
        eligible = self.selection_order(plan, command=True).topk(min(self.cfg.command_top_k, n), dim=1).indices
        margin = self.cfg.command_safety_margin
        allowed = self.in_view(plan["candidates"], eligible, reference_traj) if self.cfg.command_in_view else None
        if command_check is not None and self.cfg.command_relative:
            does = command_check(
                gather_candidates(plan["candidates"], eligible).detach().float(),
                reference_traj.detach().float()[:, None],
            )  # (B, k)
            allowed = does if allowed is None else allowed & does
        if self.cfg.command_co_moving:  # clear of the traffic that keeps pace beside the ego (model/co_moving.py)
            clear = co_moving_clear(
                gather_candidates(plan["candidates"], eligible).detach(),
                reference_traj.detach()[:, None],
                encoded["lidar_feature"],
                self.cfg,
            )  # (B, k)
            allowed = clear if allowed is None else allowed & clear

        def passes(rows, pos, c, o):  # command_choice's test, for the candidates at ``pos`` of scenes ``rows``
            ok = (self.hazard(c, o) < 1.0) & (c <= reference_collision[rows] + margin)
            return ok if allowed is None else ok & allowed[rows, pos]

        collision, offroad = self.walk(encoded, plan, eligible, passes)
        chosen, declined = command_choice(
            eligible,
            self.hazard(collision, offroad).nan_to_num(nan=float("inf")),  # not scored: past the first that passed
            collision.nan_to_num(nan=float("inf")),
            torch.full_like(eligible[:, 0], -1),
            reference_collision,
            margin,
            allowed,
        )
        return chosen, {"command_declined": declined}

    def walk(self, encoded: EncodedState, plan: Plan, order: torch.Tensor, passes) -> Tuple[torch.Tensor, torch.Tensor]:
        """The imagined collision and off-road scores (B, k) of candidates ``order`` (B, k), scored position by
        position and only in the scenes where no earlier candidate ``passes(rows, pos, collision, offroad)`` (a
        bool (b',) for scenes ``rows`` (b',)); NaN where not scored.  The same scores as ``imagined_scores`` of the
        whole order where they are scored (rows do not interact in eval mode), at a fraction of its decoding: the
        first candidate is imagined safe in most scenes."""
        self.forecast(encoded)  # made once for every scene, before the scenes are split
        b, k = order.shape
        collision = torch.full((b, k), float("nan"), device=order.device)
        offroad = torch.full_like(collision, float("nan"))
        pending = torch.ones(b, dtype=torch.bool, device=order.device)
        for pos in range(k):
            rows = pending.nonzero()[:, 0]  # (b',)
            if rows.numel() == 0:
                break
            scores = self.imagined_scores(rows_of(encoded, rows, b), rows_of(plan, rows, b), order[rows, pos : pos + 1])
            c, o = scores[0][:, 0].float(), scores[1][:, 0].float()  # (b',)
            collision[rows, pos], offroad[rows, pos] = c, o
            pending[rows] = ~passes(rows, pos, c, o)
        return collision, offroad

    def in_view(self, candidates: torch.Tensor, eligible: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """``command_in_view``: candidates (B, N, T, 3), a command's eligible ones (B, k') and the plain choice's
        trajectory (B, T, 3) -> (B, k') whether each leaves the BEV window (``rl.rewards.beyond_view``) no further
        than the plain choice (the imagined maps, and so the collision check, end at its edges)."""
        beyond = beyond_view(gather_candidates(candidates, eligible).detach().float(), self.cfg)  # (B, k') metres
        return beyond <= beyond_view(reference.detach().float(), self.cfg)[:, None] + 1e-3

    def forward(
        self,
        features: Dict[str, torch.Tensor],
        c: Optional[torch.Tensor] = None,
        decode_imagined: Optional[bool] = None,
        command_check: Optional[Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = None,
    ) -> Dict[str, torch.Tensor]:
        """Inference: returns the selected trajectory (B, T, 3) plus candidates, scores and (optionally) the
        selected candidate's imagined maps.  C = BE(B0); with ``c`` (an encoded command) the plan is made twice,
        without the command and under C = ``c``, and the command's choice must pass the safety check against the
        plain choice (``select``).  The candidates and scores returned are the command's plan's; where the command
        was declined (``command_declined``) ``selected_index``, ``trajectory`` and the imagined maps are the plain
        plan's choice."""
        encoded = self.encode(features)
        distilled = encoded["cognitive_vector"]  # (B, cognitive_dim)
        out = self.plan(encoded, distilled)
        index, extra = self.select(encoded, out)
        rows = torch.arange(index.shape[0], device=index.device)
        trajectory = out["candidates"][rows, index]  # (B, T, 3)
        slots = self.slots(out, index)  # (B,)
        plain = out
        if c is not None:  # the command's plan, its choice judged against the plain one (``select``)
            command = c.to(distilled.device).float().expand(distilled.shape[0], -1)
            out = self.plan(encoded, command, command=True)
            reference = (trajectory, extra["selected_collision"]) if "selected_collision" in extra else None
            chosen, command_extra = self.select(encoded, out, True, reference, command_check)
            taken = chosen >= 0  # (B,): not declined
            extra = {**extra, **command_extra}
            chosen = torch.where(taken, chosen, self.selection_order(out, command=True).argmax(dim=1))  # a rolled one
            index = torch.where(taken, chosen, index)  # declined rows: the plain plan's index
            trajectory = torch.where(taken[:, None, None], out["candidates"][rows, chosen], trajectory)
        result = {**encoded, **out, **extra, "selected_index": index, "trajectory": trajectory}
        if self.cfg.decode_imagined if decode_imagined is None else decode_imagined:
            maps = self.decode_candidates(plain["wm_states"], slots, encoded.get("bev_skip"))
            if c is not None and bool(taken.any()):
                picked = self.slots(out, chosen)  # (B,)
                commanded = self.decode_candidates(out["wm_states"], picked, encoded.get("bev_skip"))
                maps = torch.where(taken.view(-1, *([1] * (maps.dim() - 1))), commanded, maps)
            result["imagined_maps"] = maps
        return result
