"""Reports a person would rather look at than read: a run's ``report.md`` (``run``, its
evaluation's first screen in ``run_evaluation``, its figures in ``run_figures``, the
several-learners section in ``learners``), the report over
seeds (``over_seeds``), the HTML renderer (``document``) and how numbers are printed
(``formatting``)."""
