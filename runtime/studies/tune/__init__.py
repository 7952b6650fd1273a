"""`linmpc tune ROBOT --method ct`: the method's MPC weights per joint, searched by Optuna.

The search: Optuna's TPE sampler (seeded) over every weight that is nonzero in the robot file, one
value per joint, log-uniform in the range the file's ``[tune]`` table gives (``[tune.<method>.
weights]`` over ``[tune.weights]``; default: the file's value divided and multiplied by
DEFAULT_RANGE_FACTOR). A weight that is zero in the file is structurally zero in the generated
code and stays zero. The study's first trial is the file's own weights, so the study always
knows what it has to beat.

A trial runs the robot's step tests (runtime/studies/steps.py) through the compiled C with the
trial's weights as run-time parameters (no regeneration), each test a task that joblib runs here,
in local processes or on a dask cluster (runtime/parallel.py); a batch of trials as wide as the
backend is asked of the study at once (Optuna's ask-and-tell interface). Objectives, lower is
better:

- ``score``: the tuning score (runtime/studies/metrics.py ``step_score``), s, averaged over the
  tests: the integral of the tracking error as a fraction of the step, plus the settling time,
  plus a price on overshoot, unreached goals and failed solves;
- ``table-i``: how far the step tests' Table I metrics (per link, the mean over the tests) are
  from the paper's Table I (for the robots whose file gives it, [studies.steps.table_i]): the
  mean over links and metrics of |measured - paper| relative to the paper's value for rise and settling time, and in units of
  TABLE_I_OVERSHOOT_SCALE_PCT for overshoot (the paper has a 0.0 %).

The trials live in Optuna's RDB storage (default ``sqlite:///results/tune_<robot>.db``; a
PostgreSQL URL works unchanged for many workers), one study per robot, method and objective: a
second run with the same storage continues the study. The best weights are printed as a
``[mpc.<method>.weights]`` snippet; ``--apply`` writes them into the robot file with a comment
saying where they came from.

The modules: ``search`` (the space, the objectives, ``Tuning``), ``apply`` (writing weights into a
robot file), ``study`` (the tuning study), ``report`` (text and figures), ``cli`` (the commands).
"""
from .apply import replace_method_weights, weights_snippet
from .cli import tune_command, tune_study_command
from .report import plot_tuning_study, tuning_study_report
from .search import Tuning, WeightSpace, table_i_distance, tune_ranges
from .study import run_tuning_study

__all__ = ["Tuning", "WeightSpace", "plot_tuning_study", "replace_method_weights", "run_tuning_study",
           "table_i_distance", "tune_command", "tune_ranges", "tune_study_command",
           "tuning_study_report", "weights_snippet"]
