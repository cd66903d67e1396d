# @package _global_
# One dependency model per primitive, on the effects parametrisation with the speed pooled
# over all primitives (speed=auto): the most accurate in range when every primitive has its
# own varied demos (README, "Transfer"). The paper's per-primitive GMM: dependency=gmm.
defaults:
  - override /dependency: linear
  - override /sharing: per_primitive
  - override /parametrisation: effects
phmm:
  anchor: true
  speed: auto
