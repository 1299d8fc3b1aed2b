# Paper, section 6.3 (b): the exploration noise's initial sigma in the DDPG baseline, 0.1, 0.3
# and 0.5 (the issue asked for 0.1-0.3; the paper's values are used), 100 training episodes,
# 20 runs; the paper finds 0.1 best in the early stage.
#
#   marketsim experiment experiments/noise_sigma.yaml --budget quick

name: noise_sigma
scenario: ../scenarios/five_platforms_paper.yaml
variants:
  sigma_0.1: {platforms.platform_1.agent: ddpg, platforms.platform_1.params.noise_sigma: 0.1}
  sigma_0.3: {platforms.platform_1.agent: ddpg, platforms.platform_1.params.noise_sigma: 0.3}
  sigma_0.5: {platforms.platform_1.agent: ddpg, platforms.platform_1.params.noise_sigma: 0.5}
budgets:
  quick: {seeds: 0-2, episodes: 15, evaluation: 3}
  paper: {seeds: 0-19, episodes: 100}
compare: [[sigma_0.1, sigma_0.3], [sigma_0.1, sigma_0.5]]
