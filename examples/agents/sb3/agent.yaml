# A Stable-Baselines3 model as a tournament entrant (docs/agents.md, "Stable-Baselines3").
# model.zip (about 2 MB) is not in the repository: `python train.py` writes it beside this
# file (about a minute of CPU). SB3's zip can run code when it loads, so the entrant loads it only
# because of `trusted: true`: enter only models you trained or whose source you trust.
agent: sb3
checkpoint: model.zip       # relative to this file's folder
params: {algo: SAC}         # the SB3 class that saved the zip; deterministic: true (greedy)
trusted: true
