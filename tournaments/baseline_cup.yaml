# Rule-based policies in cross-play: which constant or state-dependent rule earns most for the
# focal platform, in which seat, against which rivals? No learning, so it runs in minutes:
#
#   marketsim tournament tournaments/baseline_cup.yaml                 # ~1-2 min on 2 cores
#   python -m marketsim.lab.tournament tournaments/baseline_cup.yaml       # the same verb
#
# 5 entrants x 3 seats x 3 backgrounds x 3 seeds = 135 matches of 5 greedy days each. The
# results and the report go to runs/tournaments/baseline_cup/ (docs/tournaments.md).

name: baseline_cup

market:
  profile: beijing            # built-in synthetic profile, the whole day (96 intervals)

entrants:                     # name -> agent spec, as a scenario platform entry
  always: {agent: always_accept}                        # every idle driver takes Discount orders
  fixed_low: {agent: fixed_ratio, params: {ratio: 0.3}} # the paper's rivals
  fixed_mid: {agent: fixed_ratio, params: {ratio: 0.6}}
  fixed_off: {agent: fixed_ratio, params: {ratio: 0.0}} # never Discount Express
  threshold: {agent: threshold}                         # state-dependent rule (agents/rules.py)

seats: [platform_1, platform_2, platform_5]   # platform 5 has the smallest fleet

backgrounds:                  # what the other four platforms play
  fixed_low: fixed_low        # the name of an entrant: its spec
  always: always
  threshold: threshold

seeds: [0, 1, 2]              # each seed: its own evaluation days, the same for every entrant
eval_episodes: 5              # greedy evaluation days per match
reference: always             # the ranking's paired differences are taken against always_accept
