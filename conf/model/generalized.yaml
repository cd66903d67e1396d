# @package _global_
# The generalized parameter model: one dependency model shared across primitives, with the
# parametrisation and dependency that transfer best (README, "parametric tHMM"): effect
# coordinates shared by every primitive, a GMM with one component per training primitive,
# and the speed pooled over all primitives (speed=auto: pooled with effects, the dependency's
# with other parametrisations; phmm.speed=dependency: the GMM predicts it too).
defaults:
  - override /dependency: gmm_groups
  - override /sharing: shared
  - override /parametrisation: effects
phmm:
  anchor: true
  speed: auto
