# scenarios/paper_training.yaml with plain DDPG instead of pi-DDPG on platform 1: the paper's
# 1,000 training episodes, the same market, rivals, seeds and learner choices (no refiner), so
# the two runs compare episode by episode and their greedy evaluations day by day.
#
#   marketsim run scenarios/paper_training_ddpg.yaml --out runs/paper_ddpg
#   marketsim run --out runs/paper_ddpg --resume              # after Ctrl-C or a crash
#
# Every key is documented in docs/scenarios.md; training and resume in docs/training.md.

name: paper_training_ddpg
seed: 0

market:
  profile: beijing
  horizon: null               # the whole day: 96 intervals of 15 minutes
  matching: priority
  patience: 1
  fares:
    base: 0.6
    per_distance: 0.4
    discount_factor: 0.7
    type3_on_billing: discount

focal: platform_1

platforms:
  platform_1:
    agent: ddpg
    learn: true               # the section 6.3 values are the defaults (agents/ddpg_params.py, agents/pi_ddpg.py)
    params:
      gamma: 0.5                # a short horizon learns this market; docs/training.md, "Discounting"
      # What makes the learner learn this market (docs/training.md, "Learners that learn");
      # `preset: paper` instead gives the paper's choices:
      actor_output: linear      # a clipped linear output with inverted gradients, not tanh
      per_cell_credit: true     # each cell's value trained on that cell's own fares
      noise_sigma: 0.3          # wider exploration per cell (the paper: 0.1)
      cell_bias: true           # a bias per cell in the actor and the critic
      action_echo: false        # the learner does not read its own previous action
      per_alpha: 0.0            # uniform replay: prioritised replay fills batches with the last day
  default:
    agent: fixed_ratio
    params: {ratio: 0.3}

training:
  episodes: 1000              # the paper's training budget
  checkpoint_every: 10

evaluation:
  episodes: 20                # greedy evaluation days: a tighter interval than the default 5

output:
  dir: runs
