# Paper, section 6.4: pi-DDPG and DDPG on platform 1 over 1,000 training episodes against
# always-accept (the dashed line of the figures: what always-accept earns in the seat on the
# same days); the policy's evolution (episode 1, then blocks of 200 episodes) and the
# operational metrics over training come from the same runs. The paper's claims: both learners
# end above always-accept; pi-DDPG ahead in the first ~400 episodes and steadier after; the
# policy refuses Discount orders in the centre at the peaks and accepts them in the periphery
# and at night; the match rate eases from about 79% to 77% early.
#
#   marketsim experiment experiments/training_curves.yaml --budget quick
#   marketsim experiment experiments/training_curves.yaml --budget paper   # ~1.2 h per run

name: training_curves
scenario: ../scenarios/five_platforms_paper.yaml
variants:
  pi_ddpg:                      # the base: pi-DDPG, the paper's learner, on platform 1
    platforms.platform_1.params.noise_decay_episodes: 1000
    platforms.platform_1.params.per_beta_steps: 96000
  ddpg:
    platforms.platform_1.agent: ddpg
    platforms.platform_1.params.noise_decay_episodes: 1000
    platforms.platform_1.params.per_beta_steps: 96000
budgets:
  quick: {seeds: 0-1, episodes: 40, evaluation: 3}     # the first 4% of the paper's curves
  paper: {seeds: 0-2, episodes: 1000}                   # the paper shows one run; 3 seeds here
compare: [[pi_ddpg, ddpg]]
