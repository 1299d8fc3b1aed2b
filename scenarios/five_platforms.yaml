# The paper's setting: five platforms sell through one integrator in central Beijing.
# Platform 1 (the focal platform, the one the report centres on) turns the Discount Express
# option on for all its idle drivers; its four rivals turn it on for 30% of theirs.
#
#   marketsim run scenarios/five_platforms.yaml               # 3 days, report in runs/
#   marketsim run scenarios/five_platforms.yaml --episodes 20 --out runs/mine
#
# Every key is documented in docs/scenarios.md; the run folder in docs/outputs.md.

name: five_platforms
seed: 0                       # root seed: episode e of every run with this seed sees the same orders

market:
  profile: beijing            # built-in synthetic profile (37 H3 cells), or a path to a profile .npz
  horizon: null               # intervals of 15 minutes per episode; null = the whole day (96)
  matching: priority          # the integrator's rule (SPEC section 4)
  patience: 1                 # intervals an unmatched order waits before it expires
  fares:                      # normalised: a Standard trip over grid distance d pays base + per_distance * d
    base: 0.6
    per_distance: 0.4
    discount_factor: 0.7      # a Discount trip pays 70% of the Standard fare
    type3_on_billing: discount  # an "either" order served by an option-on driver is billed as Discount

focal: platform_1

platforms:                    # one entry per platform; `default:` covers any platform not listed
  platform_1:
    agent: always_accept      # discount ratio 1 in every cell and interval
  default:                    # platforms 2 to 5
    agent: fixed_ratio
    params: {ratio: 0.3}      # 30% of idle drivers accept Discount Express orders

training:
  episodes: 3                 # days played by `marketsim run` (small: a first look takes seconds)
  checkpoint_every: 10        # episodes between checkpoints of learning agents

evaluation:
  episodes: 5

output:
  dir: runs                   # run folders go to runs/<name>/<date-time>/ (relative to where you run)
