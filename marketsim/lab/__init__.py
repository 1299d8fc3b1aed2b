"""The lab: what a user runs on top of the world, the env and the agents.

Scenarios and their validation (``scenario``, ``configfile``), days played (``engine``, the
one day loop; ``daystats``, ``training``, ``signals``), runs and their folders (``runner``,
``runs``, ``seed_runs``, ``verbs``, ``rundir``, ``checkpoints``), the evaluation
(``evaluation``), the refiner's gains (``refiner_gains``), statistics (``stats``), the stylised
facts measured (``facts``, on the paired days of ``focal_days``), one platform's Gymnasium view
(``single``), where work runs side by side (``backends``), reports (``reports/``), tournaments
(``tournament/``), experiments (``experiment/``) and the CLI (``cli``, ``cliargs``).
``docs/architecture.md`` maps the rooms.
"""
