# The paper's training budget: pi-DDPG on platform 1 for 1,000 episodes (days) against four
# rivals at a discount ratio of 0.3 (section 6), with the learner parameters the paper gives at
# their section 6.3 values (the defaults: exploration declining to 0 over the 1,000 episodes,
# K_max = 10, eta = 0.1, batch 128, tau 0.005, learning rates 1e-4 / 3e-4) and the shipped
# learner's choices beyond the paper (below; `preset: paper` for the paper's own). The paper
# gives no discount factor; gamma 0.5 is the one that learned this market (docs/training.md).
#
# About 1.2 h at the runner's one torch thread (4.5 s per episode), 0.9 h with --threads 2 on a
# 2-core machine of your own (3.3 s; docs/training.md); 85 min beside its DDPG twin
# (scenarios/paper_training_ddpg.yaml) on 2026-12-17.
# Checkpoints every 10 episodes; stop at any time with Ctrl-C (or let it be killed) and
# continue with
#
#   marketsim run scenarios/paper_training.yaml --out runs/paper
#   marketsim run --out runs/paper --resume
#
# The result equals an uninterrupted run's, byte for byte, at the same --threads.

name: paper_training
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
    agent: pi_ddpg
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
      refine_bound: project     # refiner steps leave a bound when the slope turns inward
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
