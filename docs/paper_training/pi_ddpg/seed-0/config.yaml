# Resolved scenario of the run in this folder (2026-12-17 10:34:38).
# `marketsim run config.yaml --out NEW_DIR` repeats it; `marketsim run --out THIS_DIR --resume` continues it.
name: paper_training
seed: 0
market:
  profile: beijing
  horizon: null
  matching: priority
  patience: 1
  fares:
    base: 0.6
    per_distance: 0.4
    discount_factor: 0.7
    type3_on_billing: discount
focal: platform_1
platforms:
  platform_1:
    agent: pi_ddpg
    params:
      preset: null
      actor_lr: 0.0001
      critic_lr: 0.0003
      gamma: 0.5
      tau: 0.005
      batch_size: 128
      buffer_size: 50000
      learning_starts: 128
      noise_sigma: 0.3
      noise_decay_episodes: 1000
      per_alpha: 0.0
      per_beta0: 0.5
      per_beta_steps: 96000
      history_length: 4
      hidden_channels: 12
      hidden_sizes:
      - 256
      - 256
      reward_scale: 0.01
      shared_encoder: true
      per_cell_credit: true
      cell_bias: true
      action_echo: false
      actor_output: linear
      refine_steps_max: 10
      refine_lr: 0.1
      refine_bound: project
    learn: true
  platform_2:
    agent: fixed_ratio
    params:
      ratio: 0.3
    learn: false
  platform_3:
    agent: fixed_ratio
    params:
      ratio: 0.3
    learn: false
  platform_4:
    agent: fixed_ratio
    params:
      ratio: 0.3
    learn: false
  platform_5:
    agent: fixed_ratio
    params:
      ratio: 0.3
    learn: false
training:
  episodes: 1000
  checkpoint_every: 10
  keep_checkpoints: []
evaluation:
  episodes: 20
output:
  dir: runs
