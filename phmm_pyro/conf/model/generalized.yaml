# @package _global_
# The paper's generalized parameter model: one GMM dependency shared across primitives.
defaults:
  - override /dependency: gmm
  - override /sharing: shared
