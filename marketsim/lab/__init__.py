"""The lab: what a user runs on top of the world, the env and the agents.

Scenarios and their validation (``scenario``, ``configfile``), days played (``rollout``),
runs and their folders (``runs``, ``runner``, ``seeds``, ``rundir``, ``checkpoints``), the
greedy evaluation (``evaluation``), statistics (``stats``), the stylised facts measured
(``facts``, on the paired days of ``focal_days``), one platform's Gymnasium view
(``single``), reports (``reports/``), tournaments (``tournament/``), experiments
(``experiment/``) and the CLI (``cli``, ``cliargs``). ``docs/architecture.md`` maps the rooms.
"""
