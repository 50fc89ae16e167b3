# The output root that datasets, the MLflow store, reports and Hydra's run folders go under:
# $MOTORSWEEP_HOME, else the current directory (motorsweep.paths.home(), the one place that decides).
root: ${motorsweep.home:}
