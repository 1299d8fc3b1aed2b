# Paper, section 6.5: pi-DDPG against DDPG in the first 100 episodes on platforms 1, 2 and 5
# (platform 5 the sparse one), 20 independent runs each: reward curves with 25-75% bands and
# the per-episode improvement of pi-DDPG over DDPG. The paper's claims: pi-DDPG ahead early on
# platforms 1 and 2, no clear advantage on platform 5.
#
#   marketsim experiment experiments/early_platforms.yaml --budget quick

name: early_platforms
scenario: ../scenarios/baseline.yaml          # every platform at fixed_ratio 0.3
variants:
  pi_p1:
    focal: platform_1
    platforms.platform_1: &pi
      agent: pi_ddpg
      learn: true
      params: &learner {gamma: 0.5, noise_decay_episodes: 100, per_beta_steps: 9600, preset: paper}
  ddpg_p1:
    focal: platform_1
    platforms.platform_1: &ddpg {agent: ddpg, learn: true, params: *learner}
  pi_p2: {focal: platform_2, platforms.platform_2: *pi}
  ddpg_p2: {focal: platform_2, platforms.platform_2: *ddpg}
  pi_p5: {focal: platform_5, platforms.platform_5: *pi}
  ddpg_p5: {focal: platform_5, platforms.platform_5: *ddpg}
budgets:
  quick: {seeds: 0-2, episodes: 10, evaluation: 3}
  paper: {seeds: 0-19, episodes: 100, evaluation: 10}
compare: [[pi_p1, ddpg_p1], [pi_p2, ddpg_p2], [pi_p5, ddpg_p5]]
