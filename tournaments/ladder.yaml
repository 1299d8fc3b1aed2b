# A ladder: every subfolder of examples/agents/ holding an agent.yaml is an entrant named
# after its folder (the starter kits of docs/agents.md), ranked against two reference rules.
# Add a folder and rerun the same command: only the new entrant's matches are played.
#
#   marketsim tournament tournaments/ladder.yaml                    # runs/tournaments/ladder/
#
# A changed folder (its hash differs from the one recorded) stops the rerun, naming it:
# rename the folder to enter it anew, or add --replay-changed to play its matches again.
# docs/tournaments.md, "A ladder".

name: ladder

market:
  profile: beijing
  horizon: 24                 # the first 6 hours (24 intervals of 15 min): a quick ladder

entrants:                     # references beside the ladder's entrants
  always: {agent: always_accept}
  fixed_low: {agent: fixed_ratio, params: {ratio: 0.3}}

entrants_from: ../examples/agents   # relative to this file's folder

seats: [platform_1, platform_5]
backgrounds:
  fixed_low: fixed_low
  always: always

seeds: [0, 1]
eval_episodes: 2
reference: always             # named: the default could move as the ladder grows
