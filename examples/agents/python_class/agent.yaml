# An in-process Python class (docs/agents.md): this folder is an entrant as it is, in a
# tournament's entrants or a ladder. The path is relative to this file's folder.
agent: policy.py:CellRule
params: {keep_off: 0.5}
