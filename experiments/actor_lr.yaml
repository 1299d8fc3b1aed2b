# Paper, section 6.3 (a): the actor's learning rate, in the DDPG baseline. Four rates from
# 1e-2 to 1e-5, 100 training episodes each, averaged over 20 independent runs; the paper finds
# 1e-4 best (fast early convergence, steady improvement), 1e-3 faster at first but lower
# later, 1e-2 poor early and 1e-5 slow.
#
#   marketsim experiment experiments/actor_lr.yaml --budget quick    # docs/reproduction.md
#   marketsim experiment experiments/actor_lr.yaml --budget paper
#
# The learner is the paper's (`preset: paper` in the base scenario): one critic on the total
# reward, the tanh actor, sigma 0.1 declining over the 100 episodes, rank-based replay.

name: actor_lr
scenario: ../scenarios/five_platforms_paper.yaml
variants:
  lr_1e-2: {platforms.platform_1.agent: ddpg, platforms.platform_1.params.actor_lr: 1e-2}
  lr_1e-3: {platforms.platform_1.agent: ddpg, platforms.platform_1.params.actor_lr: 1e-3}
  lr_1e-4: {platforms.platform_1.agent: ddpg, platforms.platform_1.params.actor_lr: 1e-4}
  lr_1e-5: {platforms.platform_1.agent: ddpg, platforms.platform_1.params.actor_lr: 1e-5}
budgets:
  quick: {seeds: 0-2, episodes: 15, evaluation: 3}    # the first stretch of the curves
  paper: {seeds: 0-19, episodes: 100}                  # the paper's 20 runs of 100 episodes
compare: [[lr_1e-4, lr_1e-3], [lr_1e-4, lr_1e-5]]
