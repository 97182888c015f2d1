# Training config of the shipped authors_code policy (controllers/checkpoints/authors_code.pt):
# the default config under the dynamics the paper's published runs simulated.
# Fields of controllers.train_config.TrainConfig, nested by layer; anything not listed
# keeps its default (a nested group keeps the defaults of the fields it does not list).
# Command: layered-atm train --config configs/train_authors_code.yaml --out runs/authors_code
seed: 1
total_steps: 5120000          # environment steps (625 updates x 256 episodes x 32 steps)
torch_threads: 1
sim_threads: 1
device: auto
# environment: single corridor, 5 aircraft, authors_code dynamics
network: single
num_agents: 5
num_envs: 256
env:                          # layered_atm.config.EnvConfig
  dynamics: {profile: authors_code}   # the profile's turn-rate and acceleration limits
  episode_s: 150.0
  separation_km: 0.15
  max_neighbors: 6
  sensing_radius_km: 3.0
  single:                     # dense randomization
    spawn_gap_km_min: 0.3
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
    goal_heading_tolerance_deg: 180.0   # any heading at the goal: turns are easy under these dynamics
dense_share: 0.4              # 40% of the episodes dense (env.single), 60% paper Table I
plain_single: {}              # paper Table I ranges
# reward (layered_atm.rewards) and its curriculum: separation ramps over 15-50% of
# training, collision to full over 40-80%
reward:
  separation_radius_km: 0.3
  closing_gain: 1.0
  lateral_cap: 5.0
curriculum:
  final:                      # final weights; others keep layered_atm.rewards.RewardWeights
    goal: 40.0                # default 20: finishing must outweigh queueing penalties
    goal_alignment: 20.0      # default 10: arriving 90 deg off the goal heading costs half the goal
    boundary: 3.0             # default 2: conformance
    separation: 1.0           # default 2: stops the whole queue from slowing to a crawl
    time_penalty: 0.3         # per active aircraft-step
    lateral: 0.0              # off (tried 1.0 and 0.3; see docs/policy.md)
  separation_window: [0.15, 0.5]
  separation_start_scale: 0.0
  collision_window: [0.4, 0.8]
  collision_start_scale: 0.1
model:                        # controllers.model.ModelSettings
  hidden: 64
  embed: 32
  attn_layers: 1
  attn_heads: 2
  activation: tanh
# PPO
rollout_steps: 32
gamma: 0.995
gae_lambda: 0.95
lr: 0.0005
anneal_lr: true
update_epochs: 3
num_minibatches: 4
clip_coef: 0.2
vf_coef: 0.5
ent_coef: 0.003
max_grad_norm: 0.5
# warm start: behaviour cloning of the rule-based controller before PPO
bc_steps: 300                # steps of the 256 training episodes flown by the rule (+ noise)
bc_epochs: 20
bc_nll: 0.05                 # + 0.05 x Beta log-likelihood (sets the initial exploration)
critic_warmup_updates: 10    # the first 10 PPO updates train the critic only
# validation / checkpoints / logs
eval_every: 15
eval_episodes: 64
eval_seed: 10000
checkpoint_every: 15
log_window_episodes: 512
tensorboard: true
progress_bar: true
