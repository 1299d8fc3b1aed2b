# Learners against the rules and the yardstick: DDPG, pi-DDPG and cell_bandit train in their
# seat in every match (the other four platforms on the background), then all entrants are
# evaluated greedily on the same days.
#
#   marketsim tournament tournaments/learners_cup.yaml --workers 2     # 7-18 min on 2 cores
#
# 6 entrants x 2 seats x 2 backgrounds x 2 seeds = 48 matches; the 24 learning ones train for
# 15 full days each: DDPG and pi-DDPG at 3-10 s a day with one torch thread, as fast as the
# host is (18 min with --workers 1 on 2026-12-17, before cell_bandit joined; docs/performance.md),
# cell_bandit at under a second. A modest budget: the paper trains for 1,000 days, so read the
# deep learners' rows as "after 15 days", not as what they can reach.
# An interrupted run resumes where it stopped with the same command.

name: learners_cup

market:
  profile: beijing

entrants:
  ddpg:
    agent: ddpg
    train_episodes: 15          # training days in each of its matches (learn: true implied)
    params:
      gamma: 0.5                # a short horizon learns this market; docs/training.md, "Discounting"
      noise_decay_episodes: 15  # exploration noise reaches 0 within the 15 days
      per_beta_steps: 1440      # importance-sampling beta reaches 1 after 15 x 96 updates
      # the shipped learner's choices (docs/training.md, "Learners that learn")
      actor_output: linear
      per_cell_credit: true
      noise_sigma: 0.3
      cell_bias: true
      action_echo: false
      per_alpha: 0.0
  pi_ddpg:
    agent: pi_ddpg
    train_episodes: 15
    params:
      gamma: 0.5                # a short horizon learns this market; docs/training.md, "Discounting"
      noise_decay_episodes: 15
      per_beta_steps: 1440
      actor_output: linear
      per_cell_credit: true
      noise_sigma: 0.3
      cell_bias: true
      action_echo: false
      per_alpha: 0.0
      refine_bound: project
  cell_bandit:                  # the yardstick: a per-cell contextual bandit (docs/training.md)
    agent: cell_bandit
    train_episodes: 15
    params: {warmup_days: 5, epsilon: 0.1}
  threshold: {agent: threshold}
  always: {agent: always_accept}
  fixed_low: {agent: fixed_ratio, params: {ratio: 0.3}}

seats: [platform_1, platform_5]

backgrounds:
  fixed_low: fixed_low
  always: always

seeds: [0, 1]
eval_episodes: 5
reference: always
threads: 1                      # torch threads per match; workers x threads <= cores
