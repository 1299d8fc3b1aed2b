# The paper's setting in the sparse regime: the five-platform scenario (five_platforms.yaml)
# on `beijing_sparse`, the first synthetic profile of central Beijing, a tenth of the default's
# volume (about 3,600 orders a day, 74 drivers online at the busiest interval). Every platform
# there is as sparse as the paper's platform 5: platform 1 has an idle driver in only about a
# quarter of the cell-intervals from 6:00 to 22:00, and 80% of those hold exactly one, so its
# ratio mostly acts as a 0-1 switch (docs/model.md, "The beijing_sparse profile").
# Platform 1 learns with pi-DDPG; its four rivals accept Discount Express with 30% of their
# idle drivers.
#
#   marketsim run scenarios/beijing_sparse.yaml
#
# The evaluation's `threshold` baseline runs at its defaults (share 0.5, tuned on the default
# profile); here share 1.0 does better (tools/tune_threshold.py --profile beijing_sparse),
# so the report's threshold row understates the best simple rule of this market.

name: beijing_sparse
seed: 0

market:
  profile: beijing_sparse     # built-in: 37 H3 cells, a tenth of the default's orders and drivers
  horizon: null               # the whole day (96 intervals of 15 minutes)

focal: platform_1

platforms:
  platform_1:
    agent: pi_ddpg
    learn: true
    params:
      gamma: 0.5                # as in five_platforms.yaml (docs/training.md, "Discounting")
      noise_decay_episodes: 100  # sigma falls linearly from 0.1 to 0 over the 100 episodes
      per_beta_steps: 9600      # importance-sampling beta reaches 1 after 100 x 96 updates
      # the shipped learner's choices (docs/training.md, "Learners that learn")
      actor_output: linear
      per_cell_credit: true
      noise_sigma: 0.3
      cell_bias: true
      action_echo: false
      per_alpha: 0.0
      refine_bound: project
  default:                    # platforms 2 to 5
    agent: fixed_ratio
    params: {ratio: 0.3}

training:
  episodes: 100
  checkpoint_every: 10

evaluation:
  episodes: 5

output:
  dir: runs
