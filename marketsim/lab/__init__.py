"""The lab: what a user runs on top of the world, the env and the agents.

Scenarios and their validation (``scenario``, ``configfile``), days played (``engine``, the
one day loop; ``daystats``, ``training``, ``signals``), runs and their folders (``runner``,
``runs``, ``seed_runs``, ``verbs``, ``rundir``, ``checkpoints``), the evaluation
(``evaluation``), statistics (``stats``), the stylised facts measured
(``facts``), one platform's Gymnasium view (``single``), reports (``reports/``), tournaments
(``tournament/``) and the CLI (``cli``, ``cliargs``). ``docs/architecture.md`` maps the rooms.
"""
