# python scripts/train.py model=generalized [dependency=linear] [sharing=per_primitive]
#   [language=naive] [data=lasa | data=file data.path=demos.csv] [features=curvature]
#   [time_axis=absolute] [n_states=12] [holdout='[go behind the box left]'] [seed=1]
#   [experiment=paper] [hydra.run.dir=DIR]
defaults:
  - data: navigation
  - features: heading
  - time_axis: phase
  - dependency: gmm
  - sharing: shared
  - language: latent
  - model: generalized
  - _self_
  - experiment: null      # last: an experiment preset overrides this file's values

seed: 0
n_states: 8
# primitives left out of the shared dependency fit (their own tHMMs are still trained)
holdout: []
thmm:
  n_components: 1
  transition_prior: 1.01
  covariance_prior: 0.001
  max_iter: 100
  backend: null         # E-step: numpy | pyro; null = the faster on the device
phmm:
  relevance: 2.0
  duration_bound: 1.5
  eig_floor: 0.1
evaluate: true          # ground-truth metrics (navigation data only)
paper_figures: false    # experiment=paper turns it on
