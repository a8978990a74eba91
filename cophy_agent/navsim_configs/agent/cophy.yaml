# CoPhy agent for NAVSIM's scripts, imitation-learning (IL) stage:
#   python $NAVSIM_DEVKIT_ROOT/navsim/planning/script/run_training.py agent=cophy ...
# Found through the Hydra search-path plugin hydra_plugins/cophy_searchpath (installed with cophy-agent).
# Works with NAVSIM v1.1 (AbstractAgent without trajectory_sampling) and main / v2: CoPhyAgent takes the
# sampling itself.  Every field of cophy_agent.config.CoPhyConfig is listed under `config:` (paper preset);
# agent/cophy_tiny.yaml is the tiny preset.  Override any of them: agent.config.lr=1e-4.
# Paths come from environment variables (none is absolute here):
#   COPHY_VOCAB_PATH   trajectory vocabulary .npy (needed unless checkpoint_path holds it)
#   COPHY_PRIOR_STORE  prior store folder (token -> teacher's cognitive prior C); needed for training
#   COPHY_CHECKPOINT   checkpoint for evaluation / submission (or agent.checkpoint_path=...)
_target_: cophy_agent.agent.CoPhyAgent
_convert_: 'all'

checkpoint_path: ${oc.env:COPHY_CHECKPOINT,null}
prior_store: ${oc.env:COPHY_PRIOR_STORE,""}
requires_scene: false

trajectory_sampling:
  _target_: nuplan.planning.simulation.trajectory.trajectory_sampling.TrajectorySampling
  _convert_: 'all'
  num_poses: ${..config.num_poses}
  interval_length: ${..config.interval_length}

config:
  _target_: cophy_agent.config.CoPhyConfig
  _convert_: 'all'

  # ---- trajectory / time
  num_poses: 8  # future poses predicted (NAVSIM: 4 s at 0.5 s)
  interval_length: 0.5  # seconds between poses
  num_history_frames: 4  # frames in AgentInput (1.5 s back to now)

  # ---- modalities
  use_camera: true
  use_lidar: true

  # ---- camera features (TransFuser conventions)
  # cameras stitched left-front-right; crops are fractions of the image so the
  # TransFuser pixel crops (28 rows, 416 cols of 1080x1920) hold at any size.
  stitched_cameras: ["cam_l0", "cam_f0", "cam_r0"]
  camera_crop_rows: 0.025925925925925925  # 28 / 1080: cropped from top and bottom
  camera_crop_cols_side: 0.21666666666666667  # 416 / 1920: cropped from both sides of l0 / r0
  camera_height: 256  # stitched feature image height
  camera_width: 1024  # stitched feature image width

  # ---- LiDAR features (TransFuser conventions)
  lidar_min_x: -32.0
  lidar_max_x: 32.0
  lidar_min_y: -32.0
  lidar_max_y: 32.0
  lidar_pixels_per_meter: 4.0
  lidar_hist_max_per_pixel: 5
  lidar_split_height: 0.2  # points above it form the histogram
  lidar_max_height: 100.0
  # LiDAR sweeps in lidar_feature, one histogram channel each: channel 0 the current sweep, channel i the sweep
  # i frames (0.5 s each) back, moved into the current ego frame by AgentInput's ego poses.  One sweep cannot
  # tell a parked car from a moving one; two let the world model see motion.  Paper / TransFuser: 1
  lidar_history_frames: 1

  # ---- ego status feature
  status_dim: 8  # driving command (4) + velocity (2) + acceleration (2)

  # ---- BEV semantic maps
  bev_pixel_height: 128  # rows: x forward from 0 to 32 m
  bev_pixel_width: 256  # cols: y lateral from -32 to 32 m
  bev_pixel_size: 0.25  # metres per pixel
  # half-size of the single (axis-aligned, global) map query per scene; >= 32*sqrt(2) so that a
  # rotated ego still gets every object under its 32 x 64 m BEV window (TransFuser uses 32)
  bev_map_query_radius: 50.0
  bev_centerline_thickness: 2  # pixels
  bev_class_names: ["background", "road", "walkway", "centerline", "static_object", "vehicle", "pedestrian", "ego"]
  static_object_names: ["czone_sign", "barrier", "traffic_cone", "generic_object"]
  vehicle_names: ["vehicle"]
  pedestrian_names: ["pedestrian"]
  max_agents: 30  # agent boxes kept in the targets (nearest first)

  # ---- ego vehicle (nuPlan Pacifica)
  ego_length: 5.176
  ego_width: 2.297
  ego_rear_axle_to_center: 1.461

  # ---- world model / planning horizon
  wm_steps: 2  # K imagined steps over the horizon (paper best: 2)
  wm_horizon: 4.0  # seconds covered by the K steps

  # ---- trajectory vocabulary
  num_prototypes: 256  # N
  vocab_seed: 0
  vocab_path: ${oc.env:COPHY_VOCAB_PATH,""}  # env COPHY_VOCAB_PATH; .npy (N, num_poses, 3) from `cophy vocab`; empty: taken from the checkpoint

  # ---- encoder E_theta (TransFuser-style camera + LiDAR fusion)
  image_backbone: "resnet34"  # a timm model name, or "tiny_resnet"
  lidar_backbone: "resnet34"
  backbone_pretrained: false  # timm weights: from backbone_weights_dir, else the timm cache/hub
  backbone_weights_dir: ${oc.env:COPHY_BACKBONE_WEIGHTS_DIR,""}  # env COPHY_BACKBONE_WEIGHTS_DIR; folder with <backbone name>.safetensors / .pth files
  image_downsample: 1  # average-pool the stitched camera by this factor before the backbone
  image_token_grid: [8, 32]  # image tokens after pooling the backbone output
  bev_grid: 8  # B0 is a bev_grid x bev_grid token map over the LiDAR range (+-32 m)
  d_model: 256
  num_heads: 8
  ffn_dim: 1024
  dropout: 0.0
  fusion_layers: 2

  # ---- cognition (C, BE, cognitive score)
  text_encoder: "minilm"  # minilm (offline default, 384-d) | clip (paper: CLIP ViT-L/14 text, 768-d)
  text_encoder_path: ${oc.env:COPHY_TEXT_ENCODER_PATH,""}  # env COPHY_TEXT_ENCODER_PATH; local weights; empty: the packaged / cached default
  clip_model: "ViT-L-14"
  cognitive_dim: 384  # = the text encoder's dimension
  cognitive_proj_dim: 256  # MLP_t / MLP_c output size of the cognitive scorer
  command: ""  # a user intent ("slow down", ...): at inference C = text_encoder(command)
  command_top_k: 8  # with a command: the k candidates of highest s_co are eligible, argmax s_phy wins
  # with a command and the safety check on, an eligible candidate is taken only if it is imagined safe and its
  # imagined collision score is at most the no-command choice's + this margin; else the command is declined
  command_safety_margin: 0.0
  # L_cmd (0: off, the paper): s_co under each intent command's text ranks the candidates that comply with it
  # (relative to the expert, the checks of cognition.intent) first; the synthetic teacher never speaks in commands
  w_cmd: 0.0
  # intent compliance checks (synthetic world), relative to the logged expert at the last pose
  intent_speed_delta: 0.5  # m/s faster ("speed up") or slower ("slow down", "pull over")
  intent_lateral_offset: 1.75  # m to the left / right (half a lane) for lane changes and pulling over
  intent_stop_speed: 0.5  # m/s: "stop" means the last interval is slower than this
  # C seen by refiner / WM / scorer in training: "prior" (the teacher's C, the paper's teacher forcing),
  # "distilled" (BE(B0), what inference sees; our default, see docs/model.md) or "mixed" (per sample, the
  # prior with probability cognition_prior_prob)
  cognition_input: "distilled"
  cognition_prior_prob: 0.5

  # ---- planner: refiner pi_theta, world model WM, decoder, scores
  refiner_layers: 2
  # the raw ego status (status_feature) also feeds the refiner's offset head directly, beside the fused
  # status token in its memory: the first second of a plan is mostly the current kinematics
  refiner_ego_status: true
  # a kinematic prior inside pi_theta: T_kin = the ego status' constant turn rate and acceleration rollout plus
  # an ego-status MLP's residual (zero at the start; trained by L_kin), and
  # every candidate starts from T_p + sigmoid(g) * (T_kin - T_p), g (T, 3) learned from kinematic_gate_init.
  # Not in the paper, so off in the paper preset; on in the tiny preset, whose few hundred CPU steps leave
  # the offsets near zero: it lowers L2 at 1-2 s but raises the off-road rate and lowers the PDMS / EPDMS
  # proxies; the gate hardly learns, so its start below decides (docs/model.md, docs/results.md)
  refiner_kinematic_prior: false
  # initial gate logits g at the first and the last pose, linear in between (the same for x, y, heading):
  # the first second follows the current kinematics, the horizon's end the prototypes (their spread)
  kinematic_gate_init: [3.0, -3.0]
  kinematic_max_curvature: 0.2  # 1/m: the kinematic rollout's curvature bound (a 5 m turning radius)
  wm_layers: 2
  decoder_channels: [128, 64, 64, 32, 32]  # one x2 upsampling stage each
  # the spatial decoder also reads the scene's forward LiDAR histogram through a stride-4 conv stem (a skip at
  # the 32 x 64 stage): the 8 x 8 token grid (8 m a token) alone cannot draw agents where a footprint meets them.
  # Not in the paper (its decoder reads B_k only): off in the paper preset; measured in docs/results.md
  decoder_lidar_skip: false
  decoder_skip_channels: 16
  # agent foresight (model/agent_forecast.py): a CenterNet-style detector on the LiDAR histogram gives the other
  # agents' boxes now, the previous sweep each box's motion, and the imagined maps' obstacle classes are those
  # boxes moved to each t_k (NAVSIM replays the other agents from the log: their future is the same for every
  # candidate).  Not in the paper; needs lidar_history_frames >= 2; measured in docs/results.md
  agent_forecast: false
  agent_detector_channels: 32
  agent_detector_stride: 4  # LiDAR pixels per detector cell (1 m on the 0.25 m grid)
  agent_score_threshold: 0.3  # detections below it draw nothing in the forecast
  agent_match_margin: 0.5  # m around a box where its points are looked for
  agent_match_reach: 8.0  # m along a box's axis between sweeps (16 m/s)
  agent_match_lateral: 0.5  # m across it
  # boxes shorter than 2 m (pedestrians, small objects) search this far along and across
  agent_match_small: 1.5
  agent_match_step: 0.25  # m between tried shifts along the axis
  agent_match_min_points: 0.4  # summed histogram value under a box below which it stands still
  agent_match_gain: 0.05  # share of points a shift must explain beyond no shift
  score_channels: 128
  # the physical score also reads each candidate's offset from T_kin, T_hat - T_kin (scaled by
  # refiner_offset_norm): with the kinematic prior on, how far a candidate leaves the current kinematics is
  # what separates it from the expert at 1-2 s; needs refiner_kinematic_prior
  score_kinematic_offset: false
  trajectory_norm: [32.0, 16.0, 1.0]  # x, y, heading scales of TE / regressors
  # x, y, heading scales of the refiner's offsets: residuals to a prototype are ~1 m, and with the trajectory's
  # 32 m scale one optimiser step moved every candidate by metres
  refiner_offset_norm: [2.0, 1.0, 0.1]
  selection_threshold: 0.5  # psi: candidates with s_co >= psi are eligible
  # safety check at selection (also with a command): walk the first safety_top_k candidates of the selection's
  # order and take the first that is imagined safe: soft collision score on its imagined maps below
  # safety_collision_threshold and soft off-road score on the decoded current map below
  # safety_offroad_threshold; where none is, the least hazardous (the larger of the two scores over its
  # threshold).  0: off (the paper).  The tiny decoder's collision scores lie in 0.1-0.3, so at 0.5 the check
  # acts on off-road only (a cut calibrated on validation cost more than it gave: docs/results.md)
  safety_top_k: 0
  safety_collision_threshold: 0.5
  safety_offroad_threshold: 0.5
  decode_imagined: true  # decode the selected candidate's imagined maps at inference

  # ---- losses (L_IL = sum of weighted terms)
  # nearest: the candidate whose prototype is nearest the expert | all | nearest+selected: the mean of the
  # nearest and the one s_phy currently picks (trains the candidate inference uses)
  traj_loss_candidates: "nearest"
  # False: the world model and both scorers see the candidates detached, so only L_traj (and, in the RL
  # stage, the policy gradient) moves the refiner; True: L_phy, L_WM and L_co also push the candidates
  # towards what is easy to score
  score_gradient_to_refiner: false
  phy_sigma: 1.0  # s_phy target = softmax(-d / sigma), d = mean L2 to the expert (m)
  co_temperature: 0.1  # epsilon of the InfoNCE cognitive loss
  co_num_negatives: 5  # farthest candidates used as negatives
  focal_gamma: 2.0
  wm_loss_steps: "all"  # all: supervise every imagined step of candidate j | last: B_K only (paper)
  w_traj: 1.0
  w_kin: 1.0  # L_kin = L1(T_kin, T_expert), with refiner_kinematic_prior
  w_distill: 1.0
  w_wm: 1.0
  w_phy: 1.0
  w_co: 1.0
  w_map: 1.0  # current-map auxiliary loss on the decoded B0
  w_det: 1.0  # the agent detector's CenterNet loss (with agent_forecast)

  # ---- rewards from BEV maps (RL stage; on ground-truth maps: the raster driving score)
  # DAC reads the current map (the static layout does not move in the current ego frame); NC and TTC read
  # the map nearest in time to each pose among (now, t_1 .. t_K).  See docs/rl.md.
  reward_obstacle_classes: ["static_object", "vehicle", "pedestrian"]  # NC
  reward_agent_classes: ["vehicle", "pedestrian"]  # TTC's "other agents"
  # DAC: agents stand on the road now, so their pixels (and the ego box) count as drivable in the current map
  reward_drivable_classes: ["road", "centerline", "static_object", "vehicle", "pedestrian", "ego"]
  reward_prob_threshold: 0.5  # a pixel is obstacle / drivable when its probability >= this
  reward_dac_margin: 0.3  # metres the footprint may stick out of the drivable area
  reward_ttc_cell: 2  # agent pixels are max-pooled into cells of this many pixels for d_min
  reward_ttc_max_cells: 512  # agent boundary cells kept per map (nearest to the ego first)
  ep_horizon: 4.0  # R_EP: mu_v = v_ego * ep_horizon
  ep_sigma_frac: 0.3  # sigma_v = max(ep_sigma_frac * mu_v, ep_sigma_min)
  ep_sigma_min: 2.0
  ttc_d0: 5.0  # R_TTC = sigmoid((d_min - ttc_d0) / ttc_scale)
  ttc_scale: 2.0
  comf_acc_scale: 2.0  # R_comf = exp(-a_mean / comf_acc_scale) * exp(-j_mean / comf_jerk_scale)
  comf_jerk_scale: 5.0
  r_w_nc: 1.0  # R_phy weights (paper: 1, 1, 0.4, 0.4, 0.2)
  r_w_dac: 1.0
  r_w_ep: 0.4
  r_w_ttc: 0.4
  r_w_comf: 0.2
  r_w_co: 1.0  # R = R_phy + r_w_co * R_co

  # ---- GRPO stage (stage="rl": only the refiner and its Gaussian policy train)
  stage: "il"  # il: imitation learning | rl: GRPO from an IL checkpoint (rl_init_checkpoint)
  rl_init_checkpoint: ${oc.env:COPHY_RL_INIT_CHECKPOINT,""}  # env COPHY_RL_INIT_CHECKPOINT; the IL checkpoint the RL stage starts from (loaded at construction)
  rl_group_size: 8  # G samples per scene
  rl_clip: 0.2  # PPO-clip range
  rl_epochs_per_batch: 2  # E: each batch's samples enter E consecutive updates
  rl_entropy_coef: 0.001
  rl_il_coef: 0.2  # objective = surrogate + entropy bonus - rl_il_coef * L_IL
  rl_adv_eps: 0.0001  # phi in A = (R - mean) / (std + phi)
  # policy noise: "acceleration" (offsets = double integral of white noise: smooth samples) | "white"
  rl_noise: "acceleration"
  # std of the noise per coordinate x, y (m), heading (rad); with "acceleration" the offset at the last pose
  # has about 14x this std (0.7 m, 0.3 m, 0.04 rad)
  rl_init_std: [0.05, 0.02, 0.003]
  rl_log_std_min: -8.0  # log-std bounds (applied with a smooth tanh squash)
  rl_log_std_max: 0.5
  rl_learn_std: true  # False: the std stays at rl_init_std
  rl_lr: 1e-05  # paper
  rl_max_epochs: 10  # paper

  # ---- optimisation
  lr: 5e-05
  weight_decay: 0.01
  max_epochs: 30
  warmup_epochs: 1.0
  batch_size: 8
  schedule_total_steps: 0  # >0: step-wise warm-up + cosine over this many steps; 0: per epoch
