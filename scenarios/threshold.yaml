# A state-dependent rule for platform 1 against four rivals at 0.3.
# `threshold` keeps off the discount option only as many idle drivers as the cell's waiting
# Standard-paying orders (types 2 and 3) can absorb, with an expected `share` of them won
# against the rivals; the rest take discount orders. So the option is off in the centre at
# peak hours and on in the periphery and at night.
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
      share: 0.35             # expected share of a cell's type 2 and 3 orders this platform wins (>= 0)
      floor: 0.0              # lowest discount ratio the rule sets, in [0, 1]
  default:                    # platforms 2 to 5
    agent: fixed_ratio
    params: {ratio: 0.3}

training:
  episodes: 3

output:
  dir: runs
