# The yardstick: platform 1 learns with `cell_bandit`, a per-cell contextual bandit (a ridge
# regression per ratio on what the platform observes of each cell, refitted after every day
# on the cells' own fares), on the market of scenarios/five_platforms.yaml. It is what a
# learner should reach in this near-myopic market; docs/training.md holds the deep learners
# to it ("The yardstick").
#
#   marketsim run scenarios/cell_bandit.yaml                  # about a minute
#   marketsim run scenarios/cell_bandit.yaml --episodes 20 --out runs/bandit-20
#
# Every key is documented in docs/scenarios.md; the agent in agents/bandit.py.

name: cell_bandit
seed: 0                       # root seed: the same days as five_platforms with the same seed

market:
  profile: beijing
  horizon: null
  matching: priority
  patience: 1

focal: platform_1

platforms:
  platform_1:
    agent: cell_bandit
    learn: true               # explore, and refit after each day
    params:
      arms: [0.0, 0.25, 0.5, 0.75, 1.0]  # the ratios a cell chooses from
      warmup_days: 5          # uniformly random arms per cell for the first days
      epsilon: 0.1            # then each cell explores a random arm with this chance
  default:                    # platforms 2 to 5
    agent: fixed_ratio
    params: {ratio: 0.3}

training:
  episodes: 100
  checkpoint_every: 10

evaluation:
  episodes: 10

output:
  dir: runs
