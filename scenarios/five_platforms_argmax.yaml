# The deep learner that closes most of the gap to the yardstick: scenarios/five_platforms.yaml
# with two changes found on 2026-12-18 (docs/training.md, "Why the deep learners fall short"):
# each cell's critic predicts this interval's fares only (gamma 0: the market is myopic cell by
# cell), and the action is the critic's own argmax, searched cell by cell over 11 ratios
# (refiner: grid), instead of the actor's action refined by gradient steps. On seeds 70-74 it is
# at +4.66% over always-accept after 20 days and +5.54% after 40, against +0.25% and +2.92% for
# five_platforms.yaml and +6.59% for cell_bandit on the same days. The search adds about 25 ms
# to each interval's act (37 against 14 ms, measured on the first day beside other runs).
#
#   marketsim run scenarios/five_platforms_argmax.yaml --episodes 40
#
name: five_platforms_argmax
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

focal: platform_1

platforms:                    # one entry per platform; `default:` covers any platform not listed
  platform_1:
    agent: pi_ddpg            # DDPG + the refiner (paper section 5); parameters in agents/ddpg_params.py
    learn: true               # explore and learn during the run: one update per interval
    params:
      gamma: 0.0                # each cell's critic: this interval's fares, no bootstrapped rest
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
      refiner: grid             # the action: the critic's argmax cell by cell (refine_grid 11, refine_sweeps 3)
  default:                    # platforms 2 to 5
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
