"""Experiments: variants of a scenario over seeds (``marketsim experiment``).

- ``load_experiment(path)``: the file validated, every variant a ``Scenario`` (``config``);
- ``run_experiment(experiment, budget, out, backend=..., workers=...)``: every variant's run
  over seeds, resumable, on the local machine or Ray (``run``);
- ``write_report(experiment, budget, out)``: ``results.csv``, ``evaluation.csv``, the figures
  and ``report.md`` (``report``, ``figures``).

``docs/reproduction.md`` describes the files and the paper's experiments shipped in
``experiments/``.
"""

from marketsim.lab.experiment.config import Experiment, ExperimentError, load_experiment
from marketsim.lab.experiment.run import ExperimentOutcome, default_out_dir, run_experiment

__all__ = [
    "Experiment",
    "ExperimentError",
    "ExperimentOutcome",
    "default_out_dir",
    "load_experiment",
    "run_experiment",
]
