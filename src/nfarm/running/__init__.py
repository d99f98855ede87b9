"""Running policies: batched rollouts, checking runs, evaluation, plots and the worker pool."""
