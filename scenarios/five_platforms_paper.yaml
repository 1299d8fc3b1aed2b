# scenarios/five_platforms.yaml with the paper's learner (`preset: paper`): one critic on
# the platform's total reward, the tanh actor, sigma 0.1, rank-based prioritised replay, the
# refiner's freeze at the bounds, the observation as the market gives it. Same market, seeds,
# budget and schedules as the shipped scenario, so the two compare run for run
# (docs/training.md, "Learners that learn").
#
#   marketsim run scenarios/five_platforms_paper.yaml

name: five_platforms_paper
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
      gamma: 0.5                # a short horizon learns this market; docs/training.md, "Discounting"
      # Section 6.3 values are the defaults (learning rates, tau, batch 128, K_max 10,
      # eta 0.1). The schedules are fitted to this run's budget of 100 episodes instead of
      # the paper's 1,000, so exploration still ends and beta still reaches 1:
      noise_decay_episodes: 100  # sigma falls linearly to 0 over the 100 episodes
      per_beta_steps: 9600      # importance-sampling beta reaches 1 after 100 x 96 updates
      preset: paper             # the paper's learner: one critic on the total reward, tanh
                                # output, sigma 0.1, rank-based replay, the refiner's freeze
  default:                    # platforms 2 to 5
    agent: fixed_ratio
    params: {ratio: 0.3}      # 30% of idle drivers accept Discount Express orders

training:
  # Measured 3.3-4.5 s per training episode of the whole day (2-core machine, 2026-12-14;
  # docs/training.md), so 100 episodes plus the evaluation take about 6 minutes; on the
  # slower host of 2026-12-16, beside another job, 12 min 34 s.
  episodes: 100               # days played by `marketsim run`
  checkpoint_every: 10        # episodes between checkpoints (also at the end and on Ctrl-C)

evaluation:
  episodes: 10                # greedy evaluation days at the end of the run (0 = skip)

output:
  dir: runs                   # run folders go to runs/<name>/<date-time>/ (relative to where you run)
