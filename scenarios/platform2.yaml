# five_platforms.yaml with the learner in platform 2's seat: the paper's second-largest
# platform, one of the two with "medium or large driver supply" where it expects pi-DDPG's
# early advantage (section 6, early-episode comparison). The four others, platform 1
# included, turn the option on for 30% of their idle drivers. docs/training.md, "pi-DDPG
# against DDPG", reports five seeds of it:
#
#   marketsim run scenarios/platform2.yaml --seeds 0-4 --out runs/p2_pi_ddpg
#   marketsim run scenarios/platform2_ddpg.yaml --seeds 0-4 --out runs/p2_ddpg
#   .venv/bin/python tools/compare_runs.py runs/p2_pi_ddpg runs/p2_ddpg --label-a pi_ddpg --label-b ddpg

name: platform2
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

focal: platform_2

platforms:                    # one entry per platform; `default:` covers any platform not listed
  platform_2:
    agent: pi_ddpg            # platform 2 learns; platforms 1, 3, 4 and 5 at 0.3
    learn: true               # explore and learn during the run: one update per interval
    params:
      gamma: 0.5                # a short horizon learns this market; docs/training.md, "Discounting"
      # Section 6.3 values are the defaults (learning rates, tau, batch 128, K_max 10,
      # eta 0.1). The schedules are fitted to this run's budget of 100 episodes instead of
      # the paper's 1,000, so exploration still ends and beta still reaches 1:
      noise_decay_episodes: 100  # sigma falls linearly to 0 over the 100 episodes
      per_beta_steps: 9600      # importance-sampling beta reaches 1 after 100 x 96 updates
      # What makes the learner learn this market (docs/training.md, "Learners that learn");
      # `preset: paper` instead gives the paper's choices (scenarios/five_platforms_paper.yaml):
      actor_output: linear      # a clipped linear output with inverted gradients, not tanh
      per_cell_credit: true     # each cell's value trained on that cell's own fares
      noise_sigma: 0.3          # wider exploration per cell (the paper: 0.1)
      cell_bias: true           # a bias per cell in the actor and the critic
      action_echo: false        # the learner does not read its own previous action
      per_alpha: 0.0            # uniform replay: prioritised replay fills batches with the last day
      refine_bound: project     # refiner steps leave a bound when the slope turns inward
  default:                    # platforms 1, 3, 4 and 5
    agent: fixed_ratio
    params: {ratio: 0.3}      # 30% of idle drivers accept Discount Express orders

training:
  # Measured 3.3-4.5 s per training episode of the whole day (2-core machine, 2026-12-14;
  # docs/training.md), so 100 episodes plus the evaluation take about 6 minutes; on the
  # slower host of 2026-12-16, beside another job, 12 min 34 s (the paper's learner) and 15 min
  # (the shipped one, 10 evaluation days included).
  episodes: 100               # days played by `marketsim run`
  checkpoint_every: 10        # episodes between checkpoints (also at the end and on Ctrl-C)

evaluation:
  episodes: 10                # greedy evaluation days at the end of the run (0 = skip)

output:
  dir: runs                   # run folders go to runs/<name>/<date-time>/ (relative to where you run)
