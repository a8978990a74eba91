"""The cognition's part of ``CoPhyConfig``: C (text encoder), BE and the cognitive score, intent commands and their
compliance checks.  Composed by ``cophy_agent.config.CoPhyConfig`` (flat field names)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class CognitionFields:
    """C, BE, the cognitive score s_co, the intent commands and which C the planner sees in training."""

    text_encoder: str = "minilm"  # minilm (offline default, 384-d) | clip (paper: CLIP ViT-L/14 text, 768-d)
    text_encoder_path: str = ""  # local weights; empty: the packaged / cached default
    clip_model: str = "ViT-L-14"
    cognitive_dim: int = 384  # = the text encoder's dimension
    cognitive_proj_dim: int = 256  # MLP_t / MLP_c output size of the cognitive scorer
    command: str = ""  # a user intent ("slow down", ...): at inference C = text_encoder(command)
    command_top_k: int = 8  # with a command: the k candidates of highest s_co are eligible, argmax s_phy wins
    # with a command and the safety check on, an eligible candidate is taken only if it is imagined safe and its
    # imagined collision score is at most the no-command choice's + this margin; else the command is declined
    command_safety_margin: float = 0.0
    # with a command and the safety check on, an eligible candidate may leave the imagined BEV window (32 m ahead)
    # no further than the no-command choice does: beyond it nothing is imagined and the collision check passes
    # blind ("speed up" rammed vehicles 35-50 m ahead, docs/results.md)
    command_in_view: bool = False
    # with a command and the safety check on, an eligible candidate must also do what the command asks relative to
    # the no-command choice (the check of cognition.intent that the evaluation applies against the expert, here
    # against the plan the agent would drive otherwise; commands without a check are not gated); off: the paper,
    # where only s_co says which candidates match
    command_relative: bool = False
    # with a command and the safety check on, an eligible candidate may not put the ego, relative to the no-command
    # choice, on LiDAR returns that moved forward between the last two sweeps (model/co_moving.py): traffic beside
    # the ego that keeps pace with it stays where it is relative to that choice (a truck alongside that the detector
    # misses, docs/results.md "Commands that keep clear of the traffic alongside"), nor (command_co_moving_pace) on
    # those returns moved ahead at their own measured pace; off: the paper.  Needs lidar_history_frames >= 2
    command_co_moving: bool = False
    command_co_moving_horizon: float = 3.0  # s: the poses checked (traffic keeps pace for a while, not for ever)
    command_co_moving_tolerance: float = 0.75  # m: a return with one this near in the previous sweep did not move
    command_co_moving_min_value: float = 0.5  # histogram sum under a pose that blocks it (1 = 5 returns)
    # whose pace the moving returns keep over the horizon: "reference" (the no-command choice's: the candidate's pose
    # relative to it on the returns now), "measured" (each 8-connected cluster of moving returns its own, from the
    # distance its front moved between the sweeps: the candidate's own pose on the returns moved ahead), "both"
    # (blocked where either blocks; each alone let one world's failing pair through, docs/results.md "The traffic's
    # own pace")
    command_co_moving_pace: str = "both"
    # "measured": how far back along x a moving cluster's body reaches over the current sweep's returns behind it
    # (only a vehicle's front shows as moved; 0: the moving returns alone)
    command_co_moving_length: float = 10.0
    # L_cmd (0: off, the paper): s_co under each intent command's text ranks the candidates that comply with it
    # (relative to the expert, the checks of cognition.intent) first; the synthetic teacher never speaks in commands
    w_cmd: float = 0.0
    # intent compliance checks (synthetic world), relative to the logged expert at the last pose
    intent_speed_delta: float = 0.5  # m/s faster ("speed up") or slower ("slow down", "pull over")
    intent_lateral_offset: float = 1.75  # m to the left / right (half a lane) for lane changes and pulling over
    intent_stop_speed: float = 0.5  # m/s: "stop" means the last interval is slower than this
    # C seen by refiner / WM / scorer in training: "prior" (the teacher's C, the paper's teacher forcing; the
    # tests of command steering train with it) or "distilled" (BE(B0), what inference sees; our default, see
    # docs/model.md)
    cognition_input: str = "distilled"

    def _check_cognition(self) -> None:
        if self.cognition_input not in ("prior", "distilled"):
            removed = (
                " ('mixed' was removed: it lost to 'distilled', docs/model.md)"
                if self.cognition_input == "mixed"
                else ""
            )
            raise ValueError(f"cognition_input must be prior or distilled, got {self.cognition_input!r}{removed}")
        self._check_co_moving()
        if self.command_safety_margin < 0 or self.w_cmd < 0:
            raise ValueError(
                f"command_safety_margin ({self.command_safety_margin}) and w_cmd ({self.w_cmd}) must be >= 0"
            )

    def _check_co_moving(self) -> None:
        if self.command_co_moving_horizon <= 0 or self.command_co_moving_tolerance < 0:
            raise ValueError(
                f"command_co_moving_horizon must be > 0 s and command_co_moving_tolerance >= 0 m, got "
                f"{self.command_co_moving_horizon} and {self.command_co_moving_tolerance}"
            )
        if self.command_co_moving_length < 0:
            raise ValueError(f"command_co_moving_length must be >= 0 m, got {self.command_co_moving_length}")
        if self.command_co_moving_min_value <= 0:
            raise ValueError(
                f"command_co_moving_min_value must be > 0 (a histogram sum; 0 would block every pose), got "
                f"{self.command_co_moving_min_value}"
            )
        if self.command_co_moving_pace not in ("reference", "measured", "both"):
            raise ValueError(
                f"command_co_moving_pace must be reference, measured or both, got {self.command_co_moving_pace!r}"
            )
        if self.command_co_moving and not self.use_lidar:
            raise ValueError("command_co_moving reads the LiDAR: set use_lidar=True or command_co_moving=False")
        if self.command_co_moving and self.lidar_history_frames < 2:
            raise ValueError(
                "command_co_moving compares the last two LiDAR sweeps: set lidar_history_frames >= 2 (got "
                f"{self.lidar_history_frames}) or command_co_moving=False"
            )
