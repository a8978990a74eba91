"""The CoPhy model and IL stage: shapes, losses that learn, VLM-free and command inference, checkpoints."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from cophy_agent import navsim_api as nav
from cophy_agent.agent import CoPhyAgent, load_agent_state, warmup_cosine
from cophy_agent.baseline_agents import ConstantVelocityAgent, EgoStatusMLPAgent, TransFuserStyleAgent
from cophy_agent.config import RETIRED_FIELDS, CoPhyConfig
from cophy_agent.data.bev import BEVRasterizer
from cophy_agent.data.features import CoPhyFeatureBuilder
from cophy_agent.data.targets import CoPhyTargetBuilder
from cophy_agent.losses import ego_box_mask, focal_loss, world_model_targets
from cophy_agent.model.selection import hierarchical_select
from cophy_agent.model.trajectory import kinematic_rollout
from cophy_agent.synthetic.world import record_to_scene

from .conftest import N, agent_sensors, small_config


def test_every_output_has_the_documented_shape(batch):
    cfg = small_config(vocab_path=batch["vocab"])
    agent = CoPhyAgent(cfg).eval()
    b = 8
    with torch.no_grad():
        out = agent(batch["features"])
    assert out["trajectory"].shape == (b, 8, 3)
    assert out["candidates"].shape == (b, N, 8, 3)
    assert out["s_phy"].shape == out["s_co"].shape == (b, N)
    torch.testing.assert_close(out["s_phy"].sum(-1), torch.ones(b))
    assert out["bev_tokens"].shape == (b, cfg.bev_grid**2, cfg.d_model)
    assert out["cognitive_vector"].shape == (b, cfg.cognitive_dim)
    assert out["bev_semantic_map"].shape == (b, 8, 128, 256)
    assert out["imagined_maps"].shape == (b, cfg.wm_steps, 8, 128, 256)
    assert out["wm_states"].shape == (b, N, cfg.wm_steps, cfg.bev_grid**2, cfg.d_model)
    assert out["wm_egos"].shape == (b, N, cfg.wm_steps, cfg.d_model)
    rows = torch.arange(b)
    torch.testing.assert_close(out["trajectory"], out["candidates"][rows, out["selected_index"]])
    # untrained refiner: zero-initialised offsets, so T_hat = T_p (no kinematic prior by default)
    assert not cfg.refiner_kinematic_prior and "kinematic_trajectory" not in out
    torch.testing.assert_close(out["candidates"], agent.model.prototypes[None].expand(b, -1, -1, -1))
    # with the kinematic prior, T_hat starts at T_p + sigmoid(g0) * (T_kin - T_p)
    kin_agent = CoPhyAgent(cfg.replace(refiner_kinematic_prior=True)).eval()
    with torch.no_grad():
        kin_out = kin_agent(batch["features"])
    protos = kin_agent.model.prototypes[None].expand(b, -1, -1, -1)
    first, last = cfg.kinematic_gate_init
    assert first > 0 > last  # the plan's start follows T_kin, its end the prototypes
    gate = torch.sigmoid(torch.linspace(first, last, 8))[:, None]  # (T, 1)
    assert kin_out["kinematic_trajectory"].shape == (b, 8, 3)
    kin = kin_out["kinematic_trajectory"][:, None]  # (B, 1, T, 3)
    # an untrained prior is the kinematic rollout of the ego status (its residual starts at zero)
    torch.testing.assert_close(kin[:, 0], kinematic_rollout(batch["features"]["status_feature"], cfg))
    torch.testing.assert_close(kin_out["candidates"], protos + gate * (kin - protos))
    kin_agent.train()  # L_kin = L1(T_kin, T_expert) joins the IL terms
    with torch.no_grad():
        kin_agent.compute_loss(batch["features"], batch["targets"], kin_agent(batch["features"]))
    expected = torch.nn.functional.l1_loss(kin_out["kinematic_trajectory"], batch["targets"]["trajectory"])
    assert abs(kin_agent.last_loss_terms["loss_kin"] - float(expected)) < 1e-5
    agent.train()
    enc = agent(batch["features"])
    assert set(enc) == {"bev_tokens", "status_token", "ego_status", "cognitive_vector", "bev_semantic_map"}
    assert enc["ego_status"].shape == (b, cfg.status_dim)


def test_kinematic_rollout_drives_straight_follows_a_curve_and_stops():
    cfg = CoPhyConfig()
    status = torch.zeros(3, cfg.status_dim)  # command (4), velocity (2), acceleration (2)
    status[0, 4] = 10.0  # 10 m/s straight on
    status[1, 4], status[1, 7] = 10.0, 2.0  # 10 m/s, 2 m/s^2 to the left: a curve of radius 50 m
    status[2, 4], status[2, 6] = 5.0, -2.5  # 5 m/s braking at 2.5 m/s^2: stands after 2 s and 5 m
    poses = kinematic_rollout(status, cfg)  # (3, 8, 3)
    torch.testing.assert_close(poses[0, -1], torch.tensor([40.0, 0.0, 0.0]))
    radius, arc = 50.0, 40.0
    exact = [radius * math.sin(arc / radius), radius * (1 - math.cos(arc / radius)), arc / radius]
    torch.testing.assert_close(poses[1, -1], torch.tensor(exact), atol=1e-4, rtol=1e-4)
    assert poses[2, 3:, 0].tolist() == [5.0] * 5 and poses[2, 0, 0] < poses[2, 1, 0] < 5.0


def test_physical_score_reads_the_offset_from_the_kinematic_prior(batch):
    cfg = small_config(vocab_path=batch["vocab"])
    with pytest.raises(ValueError, match="refiner_kinematic_prior"):
        cfg.replace(score_kinematic_offset=True)  # T_kin exists only with the prior
    agent = CoPhyAgent(cfg.replace(refiner_kinematic_prior=True, score_kinematic_offset=True)).eval()
    head = agent.model.physical_head
    seen = {}
    plain_forward, plain_features = head.forward, head.features

    def spy(maps, egos, status, e0, kinematic_offset=None):  # what the plan's scoring reads
        seen["offset"], seen["args"] = kinematic_offset, (maps, egos, status, e0)
        return plain_features(maps, egos, status, e0, kinematic_offset)

    head.features = spy
    with torch.no_grad():
        out = agent(batch["features"])
    head.features = plain_features
    b = out["candidates"].shape[0]
    assert seen["offset"].shape == (b, N, 8, 3)  # T_hat - T_kin per candidate
    torch.testing.assert_close(seen["offset"], out["candidates"] - out["kinematic_trajectory"][:, None])
    with torch.no_grad():  # the offset changes the logits, and the head refuses to score without it
        moved = plain_forward(*seen["args"], seen["offset"] + torch.tensor([1.0, 0.0, 0.0]))
        assert (moved - plain_forward(*seen["args"], seen["offset"])).abs().max() > 1e-4
        with pytest.raises(ValueError, match="kinematic_offset"):
            plain_forward(*seen["args"])


def overfit(agent: CoPhyAgent, features, targets, steps: int = 60):
    """``steps`` AdamW steps of L_IL on one batch; returns the loss terms of every step."""
    opt = torch.optim.AdamW(agent.parameters(), lr=agent.config.lr)
    agent.train()
    history = []
    for _ in range(steps):
        loss = agent.compute_loss(features, targets, agent(features))
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(dict(agent.last_loss_terms))
    agent.eval()
    return history


@pytest.fixture(scope="module")
def trained(batch):
    """A small CoPhy overfitted on the batch with teacher forcing (C = the caption prior); records the losses."""
    torch.manual_seed(0)
    agent = CoPhyAgent(small_config(vocab_path=batch["vocab"], cognition_input="prior"))
    protos = agent.model.prototypes.clone()
    history = overfit(agent, batch["features"], batch["targets"])
    return {"agent": agent, "history": history, "prototypes": protos}


def test_overfitting_drives_every_loss_term_down(trained):
    first, last = trained["history"][:3], trained["history"][-3:]
    for term in ("loss_traj", "loss_distill", "loss_phy", "loss_co", "loss_wm", "loss_map"):
        before = np.mean([h[term] for h in first])
        after = np.mean([h[term] for h in last])
        assert after < 0.8 * before, f"{term}: {before:.4f} -> {after:.4f}"


def test_the_refiner_learns_offsets_and_its_head_is_alive(trained, batch):
    """After the overfit the offsets added to each candidate's base (T_p moved towards T_kin by the gate)
    are no longer zero, and the offset head's hidden units are alive (a dead ReLU layer once left the
    offsets at their zero initialisation, T_hat = T_p, while the loss still fell elsewhere)."""
    agent = trained["agent"]
    with torch.no_grad():
        out = agent(batch["features"])
        protos = agent.model.prototypes[None].expand(out["candidates"].shape[0], -1, -1, -1)  # (B, N, T, 3)
        base = agent.model.refiner.base(protos, batch["features"]["status_feature"])  # (B, N, T, 3)
    offsets = out["candidates"] - base  # (B, N, T, 3)
    assert offsets[..., :2].abs().mean() > 0.02  # metres
    hidden = []
    handle = agent.model.refiner.head[1].register_forward_hook(lambda m, i, o: hidden.append(o))
    with torch.no_grad():
        agent(batch["features"])
    handle.remove()
    assert (hidden[0].flatten(0, -2).abs() > 1e-3).any(0).float().mean() > 0.9  # (units,) alive somewhere


def test_prototypes_are_a_frozen_buffer(trained):
    model = trained["agent"].model
    assert "prototypes" in dict(model.named_buffers())
    assert all(p is not model.prototypes for p in model.parameters())
    assert torch.equal(model.prototypes, trained["prototypes"])


def test_inference_is_vlm_free_and_a_command_replaces_c(trained, batch):
    agent = trained["agent"]
    features = {k: v[:1] for k, v in batch["features"].items()}  # a red-light scene: the expert stops
    with torch.no_grad():
        free = agent(features)
    assert "cognitive_prior" not in features and free["trajectory"].shape == (1, 8, 3)
    # without any prior, C = BE(B0), which distillation pulled towards the scene's own caption
    prior = batch["targets"]["cognitive_prior"][:1]
    assert torch.nn.functional.cosine_similarity(free["cognitive_vector"], prior).item() > 0.5
    # an intent command replaces C; the cognitive score follows the text
    stop_text = batch["records"][0].description  # "... should stop before the stop line ..."
    go_text = next(r.description for r in batch["records"] if "go straight" in r.description)
    with torch.no_grad():
        stop = agent(features, command=stop_text)
        go = agent(features, command=go_text)
    assert not torch.allclose(go["s_co"], stop["s_co"])
    # the command also conditions the refiner (C enters pi_theta): the candidates change with it (whether
    # the plan moves the asked way: test_a_command_moves_the_selected_trajectory_the_asked_way)
    assert not torch.allclose(go["candidates"], stop["candidates"])
    # C really is the encoded command: passing the encoding as c gives the same plan
    with torch.no_grad():
        direct = agent.model(features, c=agent.encode_command(go_text))
    assert torch.equal(direct["s_co"], go["s_co"]) and torch.equal(direct["trajectory"], go["trajectory"])
    traj = agent.compute_trajectory(batch["inputs"][0], command=go_text)
    np.testing.assert_allclose(traj.poses, go["trajectory"][0].numpy(), atol=1e-5)


STOP, GO = "stop", "keep driving"


def test_a_command_moves_the_selected_trajectory_the_asked_way(batch):
    """A teacher whose text states the intent (red light: "stop", turn on green: "keep driving") trains C.
    At inference, on the same scenes, the command decides: "stop" plans stop short of "keep driving"
    in every scene (by more than 3 m on average), and in the scenes where the expert drives on it cuts the
    expert's progress in each (by more than 3 m on average).  100 steps, not the 60 of the other tests: after 60,
    with torch on one thread (``make test``'s workers) "stop" drove further than "keep driving" in three scenes;
    after 100 it stops short in every scene on one and on two threads, under three seeds (mean 6.5-12.9 m)."""
    from cophy_agent.cognition.text_encoder import build_text_encoder

    torch.manual_seed(0)
    drives_on = np.array([r.family == "turn" for r in batch["records"]])
    intent = [GO if d else STOP for d in drives_on]
    targets = {**batch["targets"], "cognitive_prior": torch.from_numpy(build_text_encoder("minilm").encode(intent))}
    agent = CoPhyAgent(small_config(vocab_path=batch["vocab"], cognition_input="prior"))
    overfit(agent, batch["features"], targets, steps=100)
    with torch.no_grad():
        stop = agent(batch["features"], command=STOP)["trajectory"][:, -1, 0].numpy()  # (B,) progress at 4 s
        go = agent(batch["features"], command=GO)["trajectory"][:, -1, 0].numpy()
    expert = batch["targets"]["trajectory"][:, -1, 0].numpy()
    assert drives_on.any() and (~drives_on).any()
    assert np.all(stop < go) and np.mean(go - stop) > 3.0, f"stop {stop.round(1)} vs keep driving {go.round(1)}"
    # where the expert drives on, "stop" cuts its progress in every scene, by more than 3 m on average.  How much in
    # one scene is the vocabulary's (the shortest prototype near it) and the host's float rounding: per-scene cuts
    # of 2.9 m and 3.2 m on one host, 0.6 m and 1.0 m on another (12.9 m in the other two scenes there)
    cut = expert[drives_on] - stop[drives_on]
    assert np.all(cut > 0.0) and cut.mean() > 3.0, f"stop {stop.round(1)} vs expert {expert.round(1)}"


def test_checkpoint_round_trip_is_exact(trained, batch, tmp_path):
    agent = trained["agent"]
    path = tmp_path / "last.ckpt"
    torch.save({"state_dict": {f"agent.{k}": v for k, v in agent.state_dict().items()}}, path)
    fresh = CoPhyAgent(agent.config.replace(vocab_path=""), checkpoint_path=str(path))
    fresh.initialize()
    fresh.eval()
    with torch.no_grad():
        a, b = agent(batch["features"]), fresh(batch["features"])
    for key in ("trajectory", "candidates", "s_phy", "s_co", "imagined_maps"):
        assert torch.equal(a[key], b[key]), key
    other = copy.deepcopy(agent.state_dict())
    other.pop("model.refiner.c_proj.weight")
    torch.save({"state_dict": {f"agent.{k}": v for k, v in other.items()}}, tmp_path / "bad.ckpt")
    with pytest.raises(ValueError, match="1 missing .*refiner.c_proj.weight"):
        load_agent_state(CoPhyAgent(agent.config), str(tmp_path / "bad.ckpt"))
    with pytest.raises(ValueError, match="vocabulary"):
        CoPhyAgent(agent.config.replace(vocab_path=""))


def test_hierarchical_selection():
    s_phy = torch.tensor([[0.5, 0.3, 0.2], [0.5, 0.3, 0.2]])
    s_co = torch.tensor([[0.1, 0.9, 0.8], [0.1, 0.2, 0.3]])
    # row 0: candidates 1 and 2 pass psi = 0.5, the higher s_phy among them is 1; row 1: none passes -> argmax s_phy
    assert hierarchical_select(s_phy, s_co, 0.5).tolist() == [1, 0]


def test_overlapping_polygons_and_boxes_draw_their_union(cfg):
    """Two boxes (or lane polygons) that overlap cover their union, the overlap included (one fillPoly call over
    both would leave it empty)."""
    raster = BEVRasterizer(cfg)
    boxes = np.array([[10.0, 0.0, 0.0, 4.5, 2.0], [12.0, 0.0, 0.0, 4.5, 2.0]])  # overlapping from 9.75 to 12.25 m
    mask, col = raster.boxes_mask(boxes), cfg.bev_pixel_width // 2
    assert mask[int(11.0 / cfg.bev_pixel_size), col]  # the overlap
    assert mask[int(8.0 / cfg.bev_pixel_size), col] and mask[int(14.0 / cfg.bev_pixel_size), col]
    assert mask.sum() == (raster.boxes_mask(boxes[:1]) | raster.boxes_mask(boxes[1:])).sum()


def test_ego_box_mask_matches_the_rasteriser_and_wm_targets_draw_it(cfg):
    pose = np.array([12.0, -3.0, 0.4])
    cv2_mask = BEVRasterizer(cfg).draw_ego(np.zeros((128, 256), np.uint8), pose) == cfg.bev_class_ids["ego"]
    torch_mask = ego_box_mask(torch.tensor(pose)[None], cfg)[0].numpy()
    agree = (cv2_mask == torch_mask).mean()
    assert agree > 0.998 and torch_mask.sum() == pytest.approx(cv2_mask.sum(), rel=0.1)
    future = torch.zeros(1, 2, 128, 256, dtype=torch.uint8)
    cand = torch.zeros(1, 8, 3)
    cand[0, :, 0] = torch.arange(1, 9) * 2.0  # 2 m per pose: 8 m at 2 s, 16 m at 4 s
    tgt = world_model_targets(future, cand, cfg)
    ego = cfg.bev_class_ids["ego"]
    assert tgt[0, 0, int(8.0 / 0.25) + 4, 128] == ego and tgt[0, 1, int(16.0 / 0.25) + 4, 128] == ego
    assert tgt[0, 0, int(16.0 / 0.25) + 4, 128] != ego


def test_focal_loss_reduces_to_cross_entropy_at_gamma_zero():
    logits = torch.randn(2, 8, 4, 5)
    target = torch.randint(0, 8, (2, 4, 5))
    torch.testing.assert_close(focal_loss(logits, target, 0.0), torch.nn.functional.cross_entropy(logits, target))
    assert focal_loss(logits, target, 2.0) < focal_loss(logits, target, 0.0)


def test_warmup_then_cosine_schedule():
    f = warmup_cosine(total=10, warmup=2)
    assert f(0) == pytest.approx(0.5) and f(1) == pytest.approx(1.0)
    assert f(2) == pytest.approx(1.0) and f(6) == pytest.approx(0.5) and f(10) == pytest.approx(0.0)


def test_baselines_plan_and_train(batch):
    cfg = small_config(vocab_path=batch["vocab"])
    f, t = batch["features"], batch["targets"]
    cv = ConstantVelocityAgent(cfg)
    out = cv(f)["trajectory"]
    v = f["status_feature"][:, 4]
    torch.testing.assert_close(out[:, -1, 0], v * 4.0)
    for cls in (EgoStatusMLPAgent, TransFuserStyleAgent):
        agent = cls(cfg).train()
        opt = torch.optim.AdamW(agent.parameters(), lr=3e-3)
        losses = []
        for _ in range(15):
            loss = agent.compute_loss(f, t, agent(f))
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss))
        assert losses[-1] < losses[0] and agent.eval()(f)["trajectory"].shape == (8, 8, 3), cls.__name__
    sampling = CoPhyAgent(cfg)._trajectory_sampling
    assert sampling.num_poses == 8 and isinstance(sampling, nav.TrajectorySampling)


@pytest.mark.parametrize("name", sorted(RETIRED_FIELDS))
def test_a_retired_field_loads_at_its_surviving_value_and_fails_naming_the_change_otherwise(name):
    from cophy_agent.training.pipeline import config_from_dict

    kept, _ = RETIRED_FIELDS[name]
    assert config_from_dict({name: kept, "lr": 0.01}) == CoPhyConfig(lr=0.01)
    if kept is None:  # an option that was off by default
        other = 0.25
    else:
        other = (not kept) if isinstance(kept, bool) else ("other" if isinstance(kept, str) else kept + 1.0)
    with pytest.raises(ValueError, match=f"'{name}' was removed .* only {name}="):
        config_from_dict({name: other})


def test_the_config_is_composed_of_one_dataclass_per_concern_beside_its_code():
    import dataclasses

    groups = [base for base in CoPhyConfig.__mro__[1:] if dataclasses.is_dataclass(base)]
    names = [f.name for g in groups for f in dataclasses.fields(g)]
    assert len(names) == len(set(names))  # each field in one concern
    assert sorted(names) == sorted(f.name for f in dataclasses.fields(CoPhyConfig))
    assert not CoPhyConfig.__dict__.get("__annotations__")  # the composition adds no field of its own
    families = {g.__module__ for g in groups}
    assert families == {f"cophy_agent.{m}.config" for m in ("data", "model", "cognition", "training", "rl")}


def test_config_validation():
    with pytest.raises(ValueError, match="decoder_channels"):
        CoPhyConfig(decoder_channels=(8, 8))  # 4 rows x 4 = 16, not 128
    with pytest.raises(ValueError, match="cognition_input must be prior or distilled.*'mixed' was removed"):
        CoPhyConfig(cognition_input="mixed")
    with pytest.raises(ValueError, match="preset"):
        CoPhyConfig.preset("huge")
    with pytest.raises(ValueError, match="kinematic_gate_init"):
        CoPhyConfig(kinematic_gate_init=(0.0,))
    assert CoPhyConfig(image_token_grid=[4, 16]).image_token_grid == (4, 16)


def test_config_and_agent_are_hydra_instantiable(batch):
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    spec = OmegaConf.create(
        {
            "_target_": "cophy_agent.agent.CoPhyAgent",
            "_convert_": "all",
            "config": {
                "_target_": "cophy_agent.config.CoPhyConfig",
                "num_prototypes": N,
                "d_model": 32,
                "num_heads": 2,
                "ffn_dim": 64,
                "image_backbone": "tiny_resnet",
                "lidar_backbone": "tiny_resnet",
                "bev_grid": 4,
                "decoder_channels": [8, 8, 8, 8, 8, 8],
                "image_token_grid": [1, 4],
                "image_downsample": 8,
                "co_num_negatives": 3,
                "vocab_path": batch["vocab"],
            },
            "trajectory_sampling": {
                "_target_": "cophy_agent.navsim_api.TrajectorySampling",
                "time_horizon": 4,
                "interval_length": 0.5,
            },
        }
    )
    agent = instantiate(spec)
    assert isinstance(agent, CoPhyAgent) and agent.config.decoder_channels == (8, 8, 8, 8, 8, 8)
    assert agent.config.image_token_grid == (1, 4) and agent._trajectory_sampling.num_poses == 8


def test_candidate_decomposition_separates_refiner_and_selection(trained, batch):
    from cophy_agent.eval.candidates import candidate_decomposition, decomposition_markdown

    agent = trained["agent"]
    features, targets = batch["features"], batch["targets"]
    pairs = [
        ({k: v[i] for k, v in features.items()}, {k: v[i] for k, v in targets.items() if torch.is_tensor(v)})
        for i in range(8)
    ]
    result = candidate_decomposition(agent, pairs, batch_size=3)  # batches of 3, 3, 2
    assert result["scenes"] == 8
    rows = {k: np.asarray(v) for k, v in result["l2_per_pose"].items()}  # (T,) each
    with torch.no_grad():
        out = agent(features)
    expert = targets["trajectory"]
    selected = (out["trajectory"][..., :2] - expert[..., :2]).norm(dim=-1).mean(0).numpy()
    np.testing.assert_allclose(rows["selected"], selected, rtol=1e-5)
    protos = agent.model.prototypes
    raw = np.mean([(protos[..., :2] - e[:, :2]).norm(dim=-1).mean(-1).min().item() for e in expert])
    np.testing.assert_allclose(rows["nearest_prototype"].mean(), raw, rtol=1e-5)
    # the best candidate is the closest on average over poses: no other candidate row beats it
    assert all(
        rows["best_candidate"].mean() <= rows[k].mean() + 1e-6 for k in ("selected", "nearest_prototype_refined")
    )
    assert 0.0 <= result["selected_is_nearest"] <= 1.0
    assert "| best candidate |" in decomposition_markdown(result, agent.config.interval_length)
    assert "kinematic_prior" not in rows  # the T_kin row only exists with the prior
    kin_agent = CoPhyAgent(agent.config.replace(refiner_kinematic_prior=True))
    kin_rows = candidate_decomposition(kin_agent, pairs, batch_size=4)["l2_per_pose"]
    with torch.no_grad():
        kin = kin_agent.eval()(features)["kinematic_trajectory"]  # (B, T, 3)
    expected = (kin[..., :2] - expert[..., :2]).norm(dim=-1).mean(0).numpy()
    np.testing.assert_allclose(np.asarray(kin_rows["kinematic_prior"]), expected, rtol=1e-5)


def test_decoder_lidar_skip_reads_the_histogram_where_it_draws(batch):
    """With ``decoder_lidar_skip`` the decoded maps (current and imagined) change near a changed LiDAR pixel of the
    forward half, far less elsewhere; the IL loss and an RL rollout run; the config refuses it without LiDAR."""
    with pytest.raises(ValueError, match="use_lidar"):
        small_config(decoder_lidar_skip=True, use_lidar=False)
    torch.manual_seed(0)
    agent = CoPhyAgent(small_config(vocab_path=batch["vocab"], decoder_lidar_skip=True)).eval()
    features = {k: v[:2] for k, v in batch["features"].items()}
    with torch.no_grad():
        out = agent(features)
        bumped = {**features, "lidar_feature": features["lidar_feature"].clone()}
        bumped["lidar_feature"][:, :, 128 + 40, 100] = 1.0  # x = 10 m, y = -7 m: BEV row 40, col 100
        out2 = agent(bumped)
    assert out["bev_skip"].shape == (2, agent.config.decoder_skip_channels, 32, 64)
    for key in ("bev_semantic_map", "imagined_maps"):
        diff = (out2[key] - out[key]).abs().flatten(0, -3).amax(0)  # (H, W)
        near, far = diff[30:50, 90:110].max(), diff[100:, 200:].max()
        assert near > 0 and far < 0.1 * near, key
    with pytest.raises(ValueError, match="skip"):
        agent.model.decoder(out["bev_tokens"])  # the skip is required when the option is on
    agent.train()
    targets = {k: (v[:2] if torch.is_tensor(v) else v[:2]) for k, v in batch["targets"].items()}
    loss = agent.compute_loss(features, targets, agent(features))
    assert torch.isfinite(loss)


def test_a_window_reaching_further_ahead_draws_and_decodes_what_lies_beyond_32_m(batch, world_cfg):
    """With the LiDAR window shifted forward (x from -16 to 48 m, the maps 192 rows) the targets draw what lies 32-48
    m ahead, their first 128 rows are TransFuser's window's maps (up to a pixel), the decoder reads only the token
    rows ahead of the ego, and the IL loss runs; the config names the field to fix when the window, the maps or the
    map query disagree."""
    near = small_config(vocab_path=batch["vocab"])
    far = near.replace(lidar_min_x=-16.0, lidar_max_x=48.0, bev_pixel_height=192, bev_map_query_radius=58.0)
    assert (near.bev_forward_token_rows, far.bev_forward_token_rows) == (2, 3)  # of bev_grid 4 (16 m a row)
    with pytest.raises(ValueError, match="set bev_pixel_height=192"):
        near.replace(lidar_min_x=-16.0, lidar_max_x=48.0)
    with pytest.raises(ValueError, match="bev_map_query_radius"):
        near.replace(lidar_min_x=-16.0, lidar_max_x=48.0, bev_pixel_height=192)
    with pytest.raises(ValueError, match="token boundary"):
        near.replace(lidar_min_x=-20.0, lidar_max_x=44.0, bev_pixel_height=176, bev_map_query_radius=58.0)

    box = np.array([[40.0, 0.0, 0.0, 4.5, 2.0]])  # a vehicle 40 m ahead: outside TransFuser's window
    assert BEVRasterizer(far).boxes_mask(box).any() and not BEVRasterizer(near).boxes_mask(box).any()
    feats, targs = [], []
    for record in batch["records"][:2]:
        scene = record_to_scene(record, world_cfg, agent_sensors(far))
        near_t = CoPhyTargetBuilder(near).compute_targets(scene)
        far_t = CoPhyTargetBuilder(far).compute_targets(scene)
        assert far_t["bev_semantic_map"].shape == (192, 256)
        assert far_t["future_bev_semantic_maps"].shape == (far.wm_steps, 192, 256)
        # TransFuser's window's map again, up to a pixel where a polygon crossed its edge at 32 m
        assert (far_t["bev_semantic_map"][:128] != near_t["bev_semantic_map"]).float().mean() < 1e-3
        assert (far_t["bev_semantic_map"][128:] == far.bev_class_ids["road"]).any()  # the road goes on past 32 m
        far_t["cognitive_prior"] = batch["targets"]["cognitive_prior"][len(targs)]
        feats.append(CoPhyFeatureBuilder(far).compute_features(scene.get_agent_input()))
        targs.append(far_t)
    features, targets = (torch.utils.data.default_collate(x) for x in (feats, targs))

    torch.manual_seed(0)
    agent = CoPhyAgent(far).eval()
    with torch.no_grad():
        out = agent(features)
        assert out["bev_semantic_map"].shape == (2, 8, 192, 256)
        assert out["imagined_maps"].shape == (2, far.wm_steps, 8, 192, 256)
        tokens = out["bev_tokens"][:1]  # (1, 16, d): row-major over x rows, row 0 is x in [-16, 0) m
        base = agent.model.decoder(tokens)
        behind, ahead = tokens.clone(), tokens.clone()
        behind[:, :4] += 1.0
        ahead[:, 4:8] += 1.0
        torch.testing.assert_close(agent.model.decoder(behind), base)  # the decoder does not read behind the ego
        assert (agent.model.decoder(ahead) - base).abs().amax() > 1e-3
    agent.train()
    assert torch.isfinite(agent.compute_loss(features, targets, agent(features)))


def test_selection_order_and_the_safety_check():
    from cophy_agent.model.selection import command_eligible, first_safe, preference

    s_phy = torch.tensor([[0.5, 0.3, 0.2, 0.0]])
    eligible = torch.tensor([[False, True, True, False]])
    assert preference(s_phy, eligible).argsort(descending=True).tolist() == [[1, 2, 0, 3]]
    assert command_eligible(torch.tensor([[0.1, 0.9, 0.8, 0.2]]), 2).tolist() == [[False, True, True, False]]
    order = torch.tensor([[1, 2, 0], [3, 0, 2]])
    hazard = torch.tensor([[0.9, 0.2, 0.1], [0.7, 0.6, 0.8]])
    # row 0: the first below 0.5 in order is candidate 2; row 1: none is safe -> the least hazardous (0)
    assert first_safe(order, hazard, 0.5).tolist() == [2, 0]
    # with a fallback margin the least hazardous replaces the first only if it is clearly less hazardous
    assert first_safe(order, hazard, 0.5, margin=0.05).tolist() == [2, 0]  # 0.6 < 0.7 - 0.05
    assert first_safe(order, hazard, 0.5, margin=0.2).tolist() == [2, 3]  # 0.6 is not below 0.7 - 0.2
    flat = torch.tensor([[1.04, 1.04, 1.0399, 1.04]])  # one score under every candidate, rounding apart
    assert first_safe(torch.tensor([[5, 6, 7, 8]]), flat, 1.0).tolist() == [7]
    assert first_safe(torch.tensor([[5, 6, 7, 8]]), flat, 1.0, margin=0.1).tolist() == [5]
    with pytest.raises(ValueError, match="safety_fallback_margin must be >= 0"):
        CoPhyConfig.tiny(safety_fallback_margin=-0.1)


def test_safety_check_moves_the_choice_off_an_imagined_collision(batch):
    """With ``safety_top_k`` the selection reads the imagined hazard of its first k candidates; a candidate the
    decoder imagines on a vehicle is passed over."""
    torch.manual_seed(0)
    cfg = small_config(vocab_path=batch["vocab"], safety_top_k=4)
    agent = CoPhyAgent(cfg).eval()
    features = {k: v[:2] for k, v in batch["features"].items()}
    with torch.no_grad():
        plain = CoPhyAgent(cfg.replace(safety_top_k=0))
        plain.load_state_dict(agent.state_dict())
        base = plain.eval()(features)
        vehicle = cfg.bev_class_ids["vehicle"]
        decoder = agent.model.decoder
        bias = decoder.net[-1].bias
        bias.zero_()
        bias[vehicle] = 50.0  # every decoded pixel is a vehicle: every candidate is an imagined collision
        out = agent(features)
    # every score ~1 over a threshold of 0.5: a hazard of ~2 (unsafe is >= 1)
    assert out["safety_hazard"].shape == (2, 4) and torch.all(out["safety_hazard"] > 1.98)
    # nothing safe: the least hazardous of the first four in order (all tie at 1.0 -> the first, plain's choice)
    torch.testing.assert_close(out["selected_index"], base["selected_index"])
    # the plain choice imagined colliding, the next in order clear: the next one is taken
    seen = []

    def scores(encoded, plan, index):  # the walk scores one place of the order per call: hazard 1.8, then 0.2
        seen.append(index)
        collision = torch.full(index.shape, 0.9 if len(seen) == 1 else 0.1)
        return collision, torch.zeros_like(collision)

    agent.model.imagined_scores = scores
    with torch.no_grad():
        moved = agent(features)
    assert len(seen) == 2 and seen[0].shape == seen[1].shape == (2, 1)  # the first two places, then it stops
    assert torch.equal(seen[0][:, 0], base["selected_index"])
    torch.testing.assert_close(moved["selected_index"], seen[1][:, 0])
    assert not torch.equal(moved["selected_index"], base["selected_index"])
    assert torch.isnan(moved["safety_hazard"][:, 2:]).all()  # past the first safe one: not decoded


def test_the_safety_walk_scores_only_undecided_scenes_and_matches_the_full_scores(batch):
    """``CoPhyModel.walk`` decodes a place of the order only in the scenes with no passing candidate before it, and
    the scores it gives equal ``imagined_scores`` of the whole order there."""
    torch.manual_seed(0)
    agent = CoPhyAgent(small_config(vocab_path=batch["vocab"], safety_top_k=4)).eval()
    model = agent.model
    features = {k: v[:4] for k, v in batch["features"].items()}
    with torch.no_grad():
        encoded = model.encode(features)
        plan = model.plan(encoded, encoded["cognitive_vector"])
        order = model.selection_order(plan).topk(4, dim=1).indices  # (4, 4)
        full_c, full_o = model.imagined_scores(encoded, plan, order)
        stop_at = torch.tensor([0, 1, 3, 3])  # scene i passes at place stop_at[i] (3: scene 3 never passes)
        calls = []

        def passes(rows, pos, c, o):
            calls.append(rows.tolist())
            return (stop_at[rows] == pos) & (rows != 3)

        c, o = model.walk(encoded, plan, order, passes)
    assert calls == [[0, 1, 2, 3], [1, 2, 3], [2, 3], [2, 3]]
    scored = torch.arange(4)[None] <= torch.tensor([0, 1, 3, 3])[:, None]  # (4, 4)
    assert torch.isnan(c[~scored]).all() and torch.isnan(o[~scored]).all()
    torch.testing.assert_close(c[scored], full_c[scored].float())
    torch.testing.assert_close(o[scored], full_o[scored].float())


def test_the_hazard_is_each_score_over_its_threshold(batch):
    cfg = small_config(
        vocab_path=batch["vocab"], safety_top_k=4, safety_collision_threshold=0.2, safety_offroad_threshold=0.8
    )
    agent = CoPhyAgent(cfg).eval()
    collision, offroad = torch.tensor([[0.1, 0.3]]), torch.tensor([[0.7, 0.1]])
    agent.model.imagined_scores = lambda encoded, plan, index: (collision, offroad)
    hazard = agent.model.imagined_hazard({}, {}, torch.zeros(1, 2, dtype=torch.long))
    # candidate 0: max(0.1 / 0.2, 0.7 / 0.8) = 0.875 (safe); candidate 1: max(1.5, 0.125) = 1.5 (collides)
    torch.testing.assert_close(hazard, torch.tensor([[0.875, 1.5]]))
    with pytest.raises(ValueError, match="safety_collision_threshold"):
        CoPhyConfig(safety_collision_threshold=0.0)


def test_presets_are_a_size_and_a_method():
    from cophy_agent.config import CPU_METHOD, TINY_SIZE

    tiny, plain = CoPhyConfig.tiny(), CoPhyConfig.tiny(method="paper")
    for name, value in TINY_SIZE.items():  # the same size either way
        assert getattr(tiny, name) == getattr(plain, name) == value, name
    for name, value in CPU_METHOD.items():  # the method: our additions, or the paper's class defaults
        assert getattr(tiny, name) == value and getattr(plain, name) == getattr(CoPhyConfig(), name), name
    assert CoPhyConfig.paper(method="cpu").agent_forecast and CoPhyConfig.paper().d_model == CoPhyConfig().d_model
    with pytest.raises(ValueError, match="unknown method 'fast'"):
        CoPhyConfig.tiny(method="fast")
