# A state-dependent rule for platform 1 against four rivals at 0.3.
# `threshold` keeps off the discount option only as many idle drivers as the cell's waiting
# Standard-paying orders (types 2 and 3) can absorb (`share` drivers per such order); the rest
# take discount orders. So the option is partly off in the centre at peak hours and on in the
# periphery and at night. On the beijing profile it earns about 4.3% more than always-accept
# (docs/model.md, fact 4); share 0.5 is near the best of tools/tune_threshold.py's sweep there.
# On beijing_sparse, where a cell holds one driver or none, share 1.0 does better.
#
#   marketsim run scenarios/threshold.yaml

name: threshold
seed: 0

market:
  profile: beijing
  horizon: null

focal: platform_1

platforms:
  platform_1:
    agent: threshold
    params:
      share: 0.5              # drivers kept off per waiting type 2 or 3 order in the cell (>= 0)
      floor: 0.0              # lowest discount ratio the rule sets, in [0, 1]
  default:                    # platforms 2 to 5
    agent: fixed_ratio
    params: {ratio: 0.3}

training:
  episodes: 3

output:
  dir: runs
