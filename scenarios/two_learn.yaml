# Two platforms learn at once: platforms 1 and 2 train pi-DDPG side by side, each with its own
# networks, replay buffer and generators, while platforms 3 to 5 stay at fixed_ratio 0.3. Each
# learner's market moves as the other learns (a non-stationary opponent), which the paper's
# single-learner setting does not have.
#
#   marketsim run scenarios/two_learn.yaml --episodes 40 --out runs/two_learn
#
# docs/tournaments.md ("Several learners at once") shows such a run and what the learners did
# to each other; docs/two_learn/ holds its report. Keys: docs/scenarios.md.

name: two_learn
seed: 0

market:
  profile: beijing
  horizon: null               # the whole day: 96 intervals of 15 minutes

focal: platform_1

platforms:
  platform_1:
    agent: pi_ddpg
    learn: true
    params:
      gamma: 0.5                # a short horizon learns this market; docs/training.md, "Discounting"
      # Schedules fitted to 40 episodes instead of the paper's 1,000 (as five_platforms.yaml
      # fits them to 100): exploration ends and beta reaches 1 within the run.
      noise_decay_episodes: 40
      per_beta_steps: 3840      # 40 x 96 updates
      # the shipped learner's choices (docs/training.md, "Learners that learn")
      actor_output: linear
      per_cell_credit: true
      noise_sigma: 0.3
      cell_bias: true
      action_echo: false
      per_alpha: 0.0
      refine_bound: project
  platform_2:
    agent: pi_ddpg
    learn: true
    params:
      gamma: 0.5                # a short horizon learns this market; docs/training.md, "Discounting"
      noise_decay_episodes: 40
      per_beta_steps: 3840
      actor_output: linear
      per_cell_credit: true
      noise_sigma: 0.3
      cell_bias: true
      action_echo: false
      per_alpha: 0.0
      refine_bound: project
  default:                    # platforms 3 to 5
    agent: fixed_ratio
    params: {ratio: 0.3}

training:
  # Two learners cost about twice one: 8.5-21 s per full-day episode at one torch thread,
  # as fast as the host is (40 episodes in 5 min 42 s on 2026-12-14, 13 min 58 s beside other
  # jobs on 2026-12-16; docs/tournaments.md).
  episodes: 40
  checkpoint_every: 10

evaluation:
  episodes: 5

output:
  dir: runs
