# The long-trial case (docs/performance.md): the case-study plant and reference,
# the reference sampled so that a trial has N = 2000 samples, 10 POILC trials.
#   python -m pipeline run --params benchmarks/long_trial.yaml
# Every key not given here has its params.yaml default.
N: 2000
trials: 10
designs: [poilc]
out: data/runs/long-trial
