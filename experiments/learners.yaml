# Beyond the paper: several platforms learning at once. Platform 1 learns with the shipped
# pi-DDPG (per-cell credit, scenarios/five_platforms.yaml) alone, beside platform 2 learning
# too, and with all five learning; its gain over always-accept on the same days in each case
# (each learning platform's own gains are in the variants' run reports, section "Several
# learners at once", and in each seed's evaluation.csv). The other learners are pi-DDPG with
# the package's defaults, which are the paper's choices (one critic on the total reward, the
# tanh actor, rank-based replay): the shipped learner among the paper's.
#
#   marketsim experiment experiments/learners.yaml --budget quick
#
# The two bandit variants joined on 2026-12-18; docs/reproduction.md gives the runs of the
# three before them.

name: learners
scenario: ../scenarios/five_platforms.yaml    # the shipped learner on platform 1
variants:
  alone: {}
  two_learn:
    platforms.platform_2: {agent: pi_ddpg, learn: true, params: {gamma: 0.5, noise_decay_episodes: 100, per_beta_steps: 9600}}
  five_learn:
    platforms.default: {agent: pi_ddpg, learn: true, params: {gamma: 0.5, noise_decay_episodes: 100, per_beta_steps: 9600}}
  # The yardstick in the same seat (docs/training.md, "The yardstick"): cell_bandit alone, and
  # among four learning rivals.
  bandit_alone:
    platforms.platform_1: {agent: cell_bandit, learn: true}
  bandit_five_learn:
    platforms.platform_1: {agent: cell_bandit, learn: true}
    platforms.default: {agent: pi_ddpg, learn: true, params: {gamma: 0.5, noise_decay_episodes: 100, per_beta_steps: 9600}}
budgets:
  quick: {seeds: 0-2, episodes: 15, evaluation: 3}
  paper: {seeds: 0-4, episodes: 100}
compare: [[alone, two_learn], [alone, five_learn], [alone, bandit_alone], [five_learn, bandit_five_learn]]
