# Paper, section 6.3 (c): the refinement steps K_max in {5, 10, 20}. The paper draws boxplots
# of the percentage Q gain, q_refined / q_actor - 1 per decision, at episodes 10, 20, 50, 100
# and 200 of one training run, and finds the gain larger early in training and growing with K
# with diminishing returns.
#
#   marketsim experiment experiments/refine_steps.yaml --budget quick    # docs/reproduction.md
#   marketsim experiment experiments/refine_steps.yaml --budget paper
#
# One run of the paper's pi-DDPG (`preset: paper`, K_max 10, the schedules of its 1,000
# episodes) keeps its checkpoints at those episodes; each is replayed on a fresh day and every
# K is scored on the same states, actor's actions and critic (marketsim.lab.refiner_gains).

name: refine_steps
scenario: ../scenarios/five_platforms_paper.yaml
variants:
  pi_ddpg:
    platforms.platform_1.params.noise_decay_episodes: 1000
    platforms.platform_1.params.per_beta_steps: 96000
budgets:
  quick: {seeds: [0], episodes: 50, evaluation: 3}     # checkpoints 10, 20, 50
  paper: {seeds: [0], episodes: 200, evaluation: 10}   # all five
refiner_gain:
  variant: pi_ddpg
  checkpoints: [10, 20, 50, 100, 200]
  steps: [5, 10, 20]
  days: 1
