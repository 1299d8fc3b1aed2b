# The smallest submission: a built-in kind with its parameters. agent.yaml is an entrant spec
# (the keys of a tournament file's entrant: agent, params, learn, checkpoint, train_episodes);
# drop the folder into a ladder's folder (`entrants_from`) and it enters under the folder's
# name, `threshold_rule`.
agent: threshold
params: {share: 0.5, floor: 0.0}   # near the best share on `beijing` (agents/rules.py)
