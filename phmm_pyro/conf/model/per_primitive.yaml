# @package _global_
# One GMM dependency model per primitive.
defaults:
  - override /dependency: gmm
  - override /sharing: per_primitive
