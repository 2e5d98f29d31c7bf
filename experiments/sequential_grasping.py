"""The paper's study: ``python -m experiments.sequential_grasping`` runs ``probgrasp.study``
(also ``probgrasp study``), with the same options and outputs; see that module."""

from probgrasp.coverage import wilson
from probgrasp.study import PRESETS, add_arguments, main, make_trials, markdown, plot, run
from probgrasp.study_stats import by_attempt, summarise

__all__ = ["PRESETS", "add_arguments", "by_attempt", "main", "make_trials", "markdown", "plot", "run", "summarise", "wilson"]

if __name__ == "__main__":
    main()
