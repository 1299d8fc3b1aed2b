# A team's own Python class in platform 1's seat, against four rivals at 0.3: the starter kit
# examples/agents/python_class/ (docs/agents.md, "In-process agents"). The class is named by
# its file, relative to this file's folder; the run's config.yaml records the absolute path.
#
#   marketsim run scenarios/user_agent.yaml
#   marketsim agents examples/agents/python_class/policy.py:CellRule    # its doc and params

name: user_agent
seed: 0

market:
  profile: beijing
  horizon: null

focal: platform_1

platforms:
  platform_1:
    agent: ../examples/agents/python_class/policy.py:CellRule
    params:
      keep_off: 0.5           # idle drivers kept option-off per waiting Standard-paying order
  default:                    # platforms 2 to 5
    agent: fixed_ratio
    params: {ratio: 0.3}

training:
  episodes: 3

output:
  dir: runs
