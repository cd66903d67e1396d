# @package _global_
# The plain tHMM: no dependency on theta (the lower bound).
defaults:
  - override /dependency: none
  - override /sharing: per_primitive
