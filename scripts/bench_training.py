"""Training-side costs on the CPU, measured side by side in one run.

* ``rewards``: trajectories scored per second (batched) by ``ground_truth_rewards`` (one-hot ground-truth
  maps shared by all samples of a scene) and by ``imagined_rewards`` (the frozen WM rolls every sample out and
  the decoder draws its K imagined maps; also split into WM + decoding vs the map queries alone);
* ``steps``: one optimiser step (forward, loss, backward, AdamW) of the IL stage vs the GRPO stage
  (stage="rl", started from the IL state dict) for the same preset and batch;
* ``compare`` (default): one IL training step of the TransFuser-style baseline, CoPhy per ``--wm-candidates``
  (0: all N rolled out, the model before the shortlist) and NAVSIM's own TransfuserModel where NAVSIM is
  importable, batches x threads, in one table;
* ``memory`` (default): peak resident memory (VmHWM of ``/proc/self/status``) of one IL training step
  in a fresh subprocess per batch size, beside the same process's peak after building the agent and inputs.

Inputs are random (features, a random vocabulary, structured random BEV maps, a random cognitive prior).

    python scripts/bench_training.py [--what compare rewards steps memory] [--wm-candidates 0 32] [--preset tiny]
        [--samples 9 64] [--memory-preset paper] [--memory-batches 1 4] [--repeats 3] [--threads 2]
        [--reference-rewards OLD_REWARDS_PY]   # e.g. git show 67c3980:cophy_agent/rl/rewards.py > OLD_REWARDS_PY
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from typing import Callable

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_common import (  # noqa: E402
    load_line,
    navsim_transfuser,
    random_features,
    random_targets,
    random_vocab_file,
    timed,
)

from cophy_agent.config import CoPhyConfig  # noqa: E402
from cophy_agent.io_utils import max_rss_mib  # noqa: E402


def timed_pair(fn_a: Callable, fn_b: Callable, repeats: int, *args):
    """Fastest seconds of ``fn_a(*args)`` and ``fn_b(*args)``, called alternately ``repeats`` times each after a
    warm-up (alternating and the minimum keep a busy shared machine from favouring either)."""
    fn_a(*args)
    fn_b(*args)
    times_a, times_b = [], []
    for _ in range(repeats):
        for fn, times in ((fn_a, times_a), (fn_b, times_b)):
            t0 = time.perf_counter()
            fn(*args)
            times.append(time.perf_counter() - t0)
    return min(times_a), min(times_b)


def make_agent(cfg: CoPhyConfig, stage: str = "il"):
    """A CoPhyAgent with a random vocabulary; for stage="rl" it starts from a saved IL state dict."""
    from cophy_agent.agent import CoPhyAgent

    il = CoPhyAgent(cfg.replace(vocab_path=random_vocab_file(cfg)))
    if stage == "il":
        return il
    ckpt = os.path.join(tempfile.mkdtemp(prefix="cophy_bench_"), "il.ckpt")
    torch.save({"state_dict": {f"agent.{k}": v for k, v in il.state_dict().items()}}, ckpt)
    return CoPhyAgent(cfg.replace(stage="rl", rl_init_checkpoint=ckpt, vocab_path=""))


def training_step(agent, optimizer, features, targets) -> float:
    predictions = agent.forward(features)
    loss = agent.compute_loss(features, targets, predictions)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return float(loss.detach())


# ----------------------------------------------------------------------------- rewards
def rollout(model, encoded, cond, traj) -> torch.Tensor:
    """What ``imagined_rewards`` does before scoring: the WM rollout and the decoding of every imagined map."""
    from cophy_agent.rl.grpo import imagined_probabilities

    states, _ = model.world_model(encoded["bev_tokens"], model.traj_encoder(traj), cond)
    return imagined_probabilities(model, states)  # (B, S, K, C, H, W)


def load_reference(path: str):
    """A reference copy of ``cophy_agent/rl/rewards.py`` (e.g. from an older commit), loaded under another name."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("reference_rewards", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def bench_rewards(name: str, cfg: CoPhyConfig, b: int, samples_list, repeats: int, reference: str = "") -> None:
    from cophy_agent.rl.grpo import imagined_rewards
    from cophy_agent.rl.rewards import ground_truth_rewards, physical_rewards

    ref = load_reference(reference) if reference else None

    agent = make_agent(cfg).eval()
    model = agent.model
    features, targets = random_features(cfg, b), random_targets(cfg, b)
    velocity = torch.stack([features["status_feature"][:, 4] * 10.0, torch.zeros(b)], dim=-1)  # (B, 2)
    with torch.no_grad():
        encoded = {**model.encode(features), "velocity": velocity}
    cond = encoded["cognitive_vector"]
    print(f"== rewards, preset {name}, {b} scenes, K={cfg.wm_steps}  [{load_line()}]")
    print(f"{'scorer':58s} {'samples/scene':>13s} {'ms/batch':>10s} {'traj/s':>10s}")
    for s in samples_list:
        protos = model.prototypes[torch.arange(s) % cfg.num_prototypes]  # (S, T, 3)
        traj = (protos[None] + 0.1 * torch.randn(b, s, cfg.num_poses, 3)).contiguous()  # (B, S, T, 3)
        with torch.no_grad():
            gt = timed(ground_truth_rewards, repeats, traj, targets, velocity, cfg)
            full = timed(imagined_rewards, repeats, model, encoded, cond, cond, traj, cfg)
            wm_dec = timed(rollout, repeats, model, encoded, cond, traj)
            future = rollout(model, encoded, cond, traj)  # (B, S, K, C, H, W)
            current = F.softmax(encoded["bev_semantic_map"], dim=1)
            queries = timed(physical_rewards, repeats, traj, current, future, velocity, cfg)
        n = b * s
        for name, sec in (
            ("ground_truth_rewards (GT maps, shared per scene)", gt),
            ("imagined_rewards (WM rollout + decode + rewards)", full),
            ("  of which WM rollout + decoding of K maps", wm_dec),
            ("  of which physical_rewards on the imagined maps", queries),
        ):
            print(f"{name:58s} {s:13d} {sec * 1e3:10.1f} {n / sec:10.1f}")
        print(f"{'ratio imagined / ground truth':58s} {s:13d} {full / gt:9.1f}x")
        if ref is not None:  # the same calls with the reference rewards module, right after
            with torch.no_grad():
                same = all(
                    torch.equal(x, y)
                    for x, y in zip(
                        ground_truth_rewards(traj, targets, velocity, cfg).values(),
                        ref.ground_truth_rewards(traj, targets, velocity, cfg).values(),
                    )
                )
                same &= all(
                    torch.equal(x, y)
                    for x, y in zip(
                        physical_rewards(traj, current, future, velocity, cfg).values(),
                        ref.physical_rewards(traj, current, future, velocity, cfg).values(),
                    )
                )
                gt_new, gt_ref = timed_pair(
                    ground_truth_rewards, ref.ground_truth_rewards, repeats, traj, targets, velocity, cfg
                )
                q_new, q_ref = timed_pair(
                    physical_rewards, ref.physical_rewards, repeats, traj, current, future, velocity, cfg
                )
            print(f"  alternating with the reference, best of {repeats}:")
            print(f"{'current ground_truth_rewards':58s} {s:13d} {gt_new * 1e3:10.1f} {n / gt_new:10.1f}")
            print(f"{'reference ground_truth_rewards':58s} {s:13d} {gt_ref * 1e3:10.1f} {n / gt_ref:10.1f}")
            print(
                f"{'current physical_rewards on the imagined maps':58s} {s:13d} {q_new * 1e3:10.1f} {n / q_new:10.1f}"
            )
            print(
                f"{'reference physical_rewards on the imagined maps':58s} {s:13d} {q_ref * 1e3:10.1f} {n / q_ref:10.1f}"
            )
            print(
                f"{'speed-up vs reference: ground truth / imagined-map queries':58s} {s:13d} "
                f"{gt_ref / gt_new:6.2f}x / {q_ref / q_new:.2f}x  (outputs bit-identical: {same})"
            )
    print()


# ----------------------------------------------------------------------------- steps
def bench_steps(name: str, cfg: CoPhyConfig, batches, repeats: int) -> None:
    il = make_agent(cfg).train()
    rl = make_agent(cfg, "rl").train()
    opt_il, opt_rl = il.get_optimizers()["optimizer"], rl.get_optimizers()["optimizer"]
    n_rl = sum(p.numel() for p in rl.parameters() if p.requires_grad)
    n_il = sum(p.numel() for p in il.parameters() if p.requires_grad)
    print(
        f"== training steps, preset {name}, G={cfg.rl_group_size}, E={cfg.rl_epochs_per_batch}, "
        f"trainable {n_il / 1e6:.2f} M (IL) / {n_rl / 1e6:.2f} M (GRPO)  [{load_line()}]"
    )
    print(f"{'step':40s} {'batch':>6s} {'ms/step':>10s} {'scenes/s':>10s}")
    for b in batches:
        features, targets = random_features(cfg, b), random_targets(cfg, b)
        t_il = timed(training_step, repeats, il, opt_il, features, targets)
        t_rl = timed(training_step, repeats, rl, opt_rl, features, targets)  # the E-batch FIFO is full after warm-up
        print(f"{'IL step':40s} {b:6d} {t_il * 1e3:10.1f} {b / t_il:10.1f}")
        print(f"{'GRPO step (+ L_IL anchor)':40s} {b:6d} {t_rl * 1e3:10.1f} {b / t_rl:10.1f}")
        print(f"{'ratio GRPO / IL':40s} {b:6d} {t_rl / t_il:9.2f}x")
    print()


# ----------------------------------------------------------------------------- side by side
def navsim_transfuser_step(b: int):
    """One training step (forward, NAVSIM's ``transfuser_loss``, backward, Adam) of NAVSIM's own ``TransfuserModel``
    with random weights and random targets of its shapes, as a callable; None where NAVSIM is not importable."""
    built = navsim_transfuser(b)
    if built is None:
        return None
    from navsim.agents.transfuser.transfuser_loss import transfuser_loss

    model, config, features = built
    model.train()
    g = torch.Generator().manual_seed(1)
    h, w = config.lidar_resolution_height, config.lidar_resolution_width
    targets = {
        "trajectory": torch.rand(b, 8, 3, generator=g),
        "agent_states": torch.rand(b, config.num_bounding_boxes, 5, generator=g),
        "agent_labels": torch.rand(b, config.num_bounding_boxes, generator=g) > 0.7,
        "bev_semantic_map": torch.randint(0, config.num_bev_classes, (b, h // 2, w), generator=g),
    }
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)

    def step() -> None:
        loss = transfuser_loss(targets, model(features), config)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return step


def bench_compare(preset: str, batches, threads_list, shortlists, repeats: int) -> None:
    """One IL training step of the TransFuser-style baseline, CoPhy per shortlist size (``wm_candidates``; 0: all
    N rolled out, the model before the shortlist) and, where importable, NAVSIM's TransfuserModel: one table."""
    from cophy_agent.baseline_agents import TransFuserStyleAgent

    cfg = CoPhyConfig.preset(preset)
    agents = {"TransFuser-style baseline": TransFuserStyleAgent(cfg).train()}
    for r in shortlists:
        name = f"CoPhy, all {cfg.num_prototypes} rolled out" if r == 0 else f"CoPhy, shortlist of {r}"
        agents[name] = make_agent(cfg.with_shortlist(r)).train()
    optimizers = {name: a.get_optimizers()["optimizer"] for name, a in agents.items()}
    cells = [(b, t) for b in batches for t in threads_list]
    rows = {name: [] for name in agents}
    navsim_row = []
    for b, threads in cells:
        torch.set_num_threads(threads)
        features, targets = random_features(cfg, b), random_targets(cfg, b)
        for name, agent in agents.items():
            rows[name].append(timed(training_step, repeats, agent, optimizers[name], features, targets))
        navsim = navsim_transfuser_step(b)
        navsim_row.append(timed(navsim, repeats) if navsim is not None else float("nan"))
    if any(v == v for v in navsim_row):
        rows["NAVSIM TransfuserModel (its loss)"] = navsim_row
    print(f"== IL training step (forward, loss, backward, optimiser), preset {preset}  [{load_line()}]")
    print("| ms per step | " + " | ".join(f"b{b}, {t} thr" for b, t in cells) + " |")
    print("|---" * (len(cells) + 1) + "|")
    for name, times in rows.items():
        print(f"| {name} | " + " | ".join(f"{x * 1e3:.0f}" for x in times) + " |")
    base = rows["TransFuser-style baseline"]
    for name, times in rows.items():
        if name.startswith("CoPhy"):
            print(f"| ratio {name} / baseline | " + " | ".join(f"{x / y:.2f}x" for x, y in zip(times, base)) + " |")
    print()


# ----------------------------------------------------------------------------- memory
def memory_child(preset: str, b: int, threads: int, shortlist: int = 0) -> None:
    """Run in a fresh process: peak RSS after setup and after one IL step (printed as one line)."""
    torch.set_num_threads(threads)
    cfg = CoPhyConfig.preset(preset).with_shortlist(shortlist)
    agent = make_agent(cfg).train()
    optimizer = agent.get_optimizers()["optimizer"]
    features, targets = random_features(cfg, b), random_targets(cfg, b)
    setup = max_rss_mib()
    t0 = time.perf_counter()
    training_step(agent, optimizer, features, targets)
    sec = time.perf_counter() - t0
    print(f"RESULT {setup:.0f} {max_rss_mib():.0f} {sec:.2f}")


def bench_memory(preset: str, batches, threads: int, shortlists=(0,)) -> None:
    print(f"== peak memory of one IL training step, preset {preset}, fresh process per row  [{load_line()}]")
    print("   (VmHWM of the process; 'setup' = agent, optimizer and inputs built, before the step)")
    print(
        f"{'wm_candidates':>13s} {'batch':>6s} {'setup MiB':>10s} {'peak MiB':>10s} {'step MiB':>10s} "
        f"{'first step s':>13s}"
    )
    for r, b in [(r, b) for r in shortlists for b in batches]:
        cmd = [sys.executable, os.path.abspath(__file__), "--memory-child", preset, str(b), str(r)]
        cmd += ["--threads", str(threads)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
        lines = [x for x in out.stdout.splitlines() if x.startswith("RESULT")]
        if out.returncode or not lines:
            print(f"{r:13d} {b:6d} failed (rc {out.returncode}): {out.stderr.strip().splitlines()[-1:]}")
            continue
        setup, peak, sec = (float(v) for v in lines[-1].split()[1:])
        print(f"{r:13d} {b:6d} {setup:10.0f} {peak:10.0f} {peak - setup:10.0f} {sec:13.1f}")
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--what", nargs="+", default=["compare", "memory"], help="compare rewards steps memory")
    parser.add_argument("--preset", default="tiny", help="preset of the reward and step benchmarks")
    parser.add_argument("--batch", type=int, default=8, help="scenes per reward batch")
    parser.add_argument("--samples", nargs="+", type=int, default=[9, 64], help="trajectories per scene")
    parser.add_argument("--step-batches", nargs="+", type=int, default=[8])
    parser.add_argument("--memory-preset", default="paper")
    parser.add_argument("--memory-batches", nargs="+", type=int, default=[1, 4])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--compare-preset", default="paper", help="preset of the side-by-side step table")
    parser.add_argument("--compare-batches", nargs="+", type=int, default=[1, 8])
    parser.add_argument("--compare-threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument(
        "--wm-candidates", nargs="+", type=int, default=[0, 32], help="CoPhy's shortlist sizes (0: all N rolled out)"
    )
    parser.add_argument("--reference-rewards", default="", help="a rewards.py to time beside the current one")
    parser.add_argument("--memory-child", nargs=3, metavar=("PRESET", "BATCH", "WM"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child:
        memory_child(args.memory_child[0], int(args.memory_child[1]), args.threads, int(args.memory_child[2]))
        return
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {args.threads} CPU threads, median of {args.repeats} runs after a warm-up\n")
    cfg = CoPhyConfig.preset(args.preset)
    if "compare" in args.what:
        bench_compare(args.compare_preset, args.compare_batches, args.compare_threads, args.wm_candidates, args.repeats)
        torch.set_num_threads(args.threads)
    if "rewards" in args.what:
        bench_rewards(args.preset, cfg, args.batch, args.samples, args.repeats, args.reference_rewards)
    if "steps" in args.what:
        bench_steps(args.preset, cfg, args.step_batches, args.repeats)
    if "memory" in args.what:
        bench_memory(args.memory_preset, args.memory_batches, args.threads, args.wm_candidates)


if __name__ == "__main__":
    main()
