# A market calibrated from logs: central Shenzhen, 53 H3 cells of resolution 7, three
# platforms. The profile scenarios/profiles/shenzhen.npz is SYNTHETIC: `marketsim calibrate`
# estimated it from logs that `marketsim synth-logs` drew from a synthetic Shenzhen profile
# (docs/calibration.md shows every command). Replace it with the profile of your own city:
#
#   marketsim calibrate --orders orders.csv --drivers drivers.csv --out profiles/mycity.npz
#   marketsim run scenarios/shenzhen.yaml --episodes 1 --out runs/shenzhen
#
# Platform names come from the profile (here platform_1 .. platform_3: the `platform` column
# of the drivers file); scenarios/profiles/shenzhen.summary.txt lists them.

name: shenzhen
seed: 0

market:
  profile: profiles/shenzhen.npz   # relative to this file's folder
  horizon: null                    # the profile's whole day: 96 intervals of 15 minutes

focal: platform_1

platforms:
  platform_1:                      # the largest fleet (half the drivers) accepts every order
    agent: always_accept
  default:                         # platform_2 and platform_3
    agent: fixed_ratio
    params: {ratio: 0.3}

training:
  episodes: 3

output:
  dir: runs
