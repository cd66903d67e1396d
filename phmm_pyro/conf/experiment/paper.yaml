# @package _global_
# The paper's experiment (DESIGN.md section 8): generalized GMM dependency fitted without
# 'go behind the box left' (its own tHMM still trained), 8 states, 8 GMM components.
defaults:
  - override /data: navigation
  - override /dependency: gmm
  - override /sharing: shared
holdout: ["go behind the box left"]
n_states: 8
paper_figures: true
