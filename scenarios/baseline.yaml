# Baseline: all five platforms turn the Discount Express option on for 30% of their idle
# drivers. Compare a policy against it episode by episode: with the same seed, episode e
# faces the same order arrivals in both runs.
#
#   marketsim run scenarios/baseline.yaml

name: baseline
seed: 0

market:
  profile: beijing            # built-in synthetic profile of central Beijing
  horizon: null               # the whole day: 96 intervals of 15 minutes

focal: platform_1             # the platform the report centres on

platforms:
  default:                    # applies to every platform (none is listed by name)
    agent: fixed_ratio
    params: {ratio: 0.3}

training:
  episodes: 3

output:
  dir: runs
