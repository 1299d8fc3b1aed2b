# Four teams' agents and one rule in one market, each entered from YAML alone (docs/agents.md):
#   platform_1  a Python class, named by its file (examples/agents/python_class/)
#   platform_2  an installed package's kind, by its entry-point name (examples/agents/plugin/:
#               `pip install examples/agents/plugin`; `make` installs it in .venv)
#   platform_3  a Python program speaking the line protocol, as a child process
#               (examples/agents/python_bot/; in bubblewrap where it is installed)
#   platform_4  the same in JavaScript, run by Node (examples/agents/node_bot/; needs `node`)
#   platform_5  the paper's rival, at 0.3
# Paths are relative to this file's folder. Each bot's stderr and any fault it makes are in the
# run folder (logs/, faults.csv, report.md).
#
#   marketsim run scenarios/open_competition.yaml
#   marketsim run scenarios/open_competition.yaml --set focal=platform_3

name: open_competition
seed: 0

market:
  profile: beijing
  horizon: null

focal: platform_1

platforms:
  platform_1:
    agent: ../examples/agents/python_class/policy.py:CellRule
    params: {keep_off: 0.5}
  platform_2:
    agent: order_mix
    params: {surplus_ratio: 1.0}
  platform_3:
    agent: process
    params:
      command: [python, -S, bot.py]
      cwd: ../examples/agents/python_bot
  platform_4:
    agent: process
    params:
      command: [node, bot.js]
      cwd: ../examples/agents/node_bot
  platform_5:
    agent: fixed_ratio
    params: {ratio: 0.3}

training:
  episodes: 2

output:
  dir: runs
