# Training config of the shipped default policy (controllers/checkpoints/default.pt): the
# nominal-world policy default_nominal (configs/train_default.yaml) fine-tuned in an
# off-nominal world. Half of the training episodes see sensing noise, neighbour dropout,
# wind from any direction with gusts, commands 3 s late (with latency compensation) and,
# in some, a non-cooperative neighbour; the other half stay nominal. About 4 min on 2 cores.
# Fields of controllers.train_config.TrainConfig; the rest as in train_default.yaml.
# Commands: layered-atm train --config configs/finetune_off_nominal.yaml --out runs/finetune
#           python -m controllers.symmetrize runs/finetune/best.pt controllers/checkpoints/default.pt
seed: 2
total_steps: 1572864          # environment steps (192 updates x 256 episodes x 32 steps)
init_policy: default_nominal  # start from the nominal-world policy (behaviour cloning skipped)
torch_threads: 1
update_threads: 2             # the PPO epochs on both cores
sim_threads: 1
device: auto
# environment: single corridor, 5 aircraft, paper dynamics
network: single
num_agents: 5
num_envs: 256
env:                          # layered_atm.config.EnvConfig
  dynamics: {profile: paper}
  episode_s: 150.0
  separation_km: 0.15
  max_neighbors: 6
  sensing_radius_km: 3.0
  single:                     # dense randomization
    spawn_gap_km_min: 0.05    # down to 0.05 km: arrivals as close as at a merge
    spawn_gap_km_max: 1.7
    initial_speed_kt_min: 60.0
    initial_speed_kt_max: 175.0
    slow_share: 0.2
    slow_v_max_kt: 140.0
    heading_offset_deg_max: 90.0
    goal_angle_deg_max: 45.0
    goal_offset_km_min: 0.5
    goal_heading_turn_ratio: 2.0
    goal_heading_jitter_deg: 15.0
dense_share: 0.4              # 40% of the episodes dense (env.single), 60% paper Table I
plain_single: {}              # paper Table I ranges
off_nominal:                  # controllers.train_config.OffNominalTraining
  share: 0.5                  # half of the episodes (dense and plain alike)
  perception: {position_noise_m: 30.0, velocity_noise_mps: 1.0, dropout: 0.2,
               track_window_s: 0.0}   # no tracker: the receptions as they are
  wind: {speed_kt: 10.0, speed_spread_kt: 10.0, from_deg_spread: 180.0, gust_kt: 3.0}
  actuation: {command_delay_s: 3.0, broadcast_intent: false}  # commands 3 s late, with
                              # latency compensation, neighbours predicted in straight flight
  noncooperative: {count: 1, mode: route, episode_share: 0.2}
# reward (layered_atm.rewards) at its final weights throughout (the policy is trained)
reward:
  separation_radius_km: 0.3
  closing_gain: 1.0
  lateral_cap: 5.0
curriculum:
  final:                      # final weights; others keep layered_atm.rewards.RewardWeights
    goal: 40.0                # default 20: finishing must outweigh queueing penalties
    goal_alignment: 150.0     # default 10: arriving 45 deg off the goal heading costs more than the goal
    boundary: 3.0             # default 2: conformance
    separation: 1.0           # default 2: stops the whole queue from slowing to a crawl
    turn_speed: 8.0           # default 0: speed above the turn envelope (brake before sharp turns)
    time_penalty: 0.5         # per active aircraft-step (TrainConfig's default 0.3)
    lateral: 0.0              # off (tried 1.0 and 0.3; see docs/policy.md)
  separation_window: [0.0, 0.0]   # the final weights from the start
  collision_window: [0.0, 0.0]
model:                        # controllers.model.ModelSettings
  hidden: 64
  embed: 32
  attn_layers: 1
  attn_heads: 2
  activation: tanh
  speed_action: setpoint      # second action = target speed, flown by a proportional throttle
# PPO
rollout_steps: 32
gamma: 0.995
gae_lambda: 0.95
lr: 0.00003
anneal_lr: true
update_epochs: 2
num_minibatches: 4
clip_coef: 0.2
vf_coef: 0.5
ent_coef: 0.003
max_grad_norm: 0.5
critic_warmup_updates: 10    # the first 10 PPO updates train the new critic only
# anchor: imitate the starting policy's Beta means (without it the fine-tune loses 3-10 kt)
bc_coef: 0.3
bc_target: init_policy
# validation / checkpoints / logs
eval_every: 15
eval_episodes: 64
eval_seed: 10000
select_by: transfer          # best.pt by zero-shot score on held-out networks:
transfer_merges: 8           # 8 junction chains (10 aircraft) + 8 merges (20 aircraft)
transfer_merge_agents: 20
checkpoint_every: 15
log_window_episodes: 512
tensorboard: true
progress_bar: true
