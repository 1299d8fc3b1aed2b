# Every platform learns: all five train pi-DDPG at once, each with its own networks, replay
# buffer and generators, from the same start. Nobody plays a fixed rule any more, so what one
# learns changes the market the other four learn in. Compare the market's service rate and each
# platform's revenue with the all-0.3 market on the same days (the multi-learner section of the
# report, marketsim/lab/tournament/multi.py).
#
#   marketsim run scenarios/all_learn.yaml --episodes 10 --out runs/all_learn
#
# Five learners cost about five times one: ~40-50 s per full-day episode on 2 cores, so the
# default budget of 20 episodes takes about 15 minutes. Keys: docs/scenarios.md.

name: all_learn
seed: 0

market:
  profile: beijing
  horizon: null

focal: platform_1

platforms:
  default:                    # all five platforms
    agent: pi_ddpg
    learn: true
    params:
      gamma: 0.5                # a short horizon learns this market; docs/training.md, "Discounting"
      noise_decay_episodes: 20  # exploration ends within the run's 20 episodes
      per_beta_steps: 1920      # 20 x 96 updates
      # the shipped learner's choices (docs/training.md, "Learners that learn")
      actor_output: linear
      per_cell_credit: true
      noise_sigma: 0.3
      cell_bias: true
      action_echo: false
      per_alpha: 0.0
      refine_bound: project

training:
  episodes: 20
  checkpoint_every: 5

evaluation:
  episodes: 3

output:
  dir: runs
