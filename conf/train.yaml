# phmm-train model=generalized [dependency=linear] [sharing=per_primitive]
#   [language=naive] [data=lasa | data=file data.path=demos.csv | data=reach3d]
#   [features=curvature | features=position] [time_axis=absolute] [n_states=12]
#   [parametrisation=state|relative|effects] [holdout='[go behind the box left]'] [seed=1]
#   [evaluate=cv cv_folds=5] [verbose=true] [experiment=paper|new_primitive] [hydra.run.dir=DIR]
defaults:
  - data: navigation
  - features: heading
  - time_axis: phase
  - dependency: gmm
  - parametrisation: state
  - sharing: shared
  - language: latent
  - _self_                # before the model preset: its phmm.* values (anchor, speed) win
  - model: generalized
  - experiment: null      # last: an experiment preset overrides this file's values
  - override hydra/job_logging: run_file

seed: 0
device: null            # cpu | cuda; null = CUDA when available (the tHMMs' tensors live there)
n_states: 8
# primitives left out of the shared dependency fit (their own tHMMs are still trained)
holdout: []
protocol: complete      # a label for comparison tables (experiment presets set it)
thmm:
  n_components: 1
  transition_prior: 1.01
  covariance_prior: 0.001
  max_iter: 100
  backend: null         # E-step: numpy | pyro; null = the faster on the device
  device: ${device}
phmm:
  theta_words: all      # all | modifiers | interactions: what the dependency sees of theta
  anchor: false         # centre predictions on the primitive's own demos
  speed: dependency     # dependency | pooled (effects only: one speed effect of the modifiers
                        # for all primitives, partially pooled intercepts) | auto (pooled with
                        # effects, else dependency)
  path: auto            # auto (effects, heading features, pooled speed: the duration follows
                        # the path length the lateral-slope gain implies) | geometric | free
  relevance: 2.0
  duration_bound: 1.5
  eig_floor: 0.1
# auto: held-out-demonstration cross-validation where the scenario has no generator behind
# it (data=file, lasa), ground truth where it has one (navigation); cv: cross-validation
# (plus ground truth where there is one); ground_truth: only that; false: no metrics.
evaluate: auto
cv_folds: 5             # stratified k-fold by demonstration within each primitive
verbose: false          # true: EM progress bars
# calibrate the environment posterior of describe uncertainty=true on held-out folds (a
# likelihood temperature per feature, stored in the model file); false: skip (describe refuses
# uncertainty=true); or {folds: 10, max_per_primitive: 25, seed: 0}
env_calibration: true
paper_figures: false    # experiment=paper turns it on
hydra:
  job:
    name: train
