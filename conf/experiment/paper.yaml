# @package _global_
# The paper's experiment (docs/design.md section 8): the generalized (shared) dependency model
# fitted without 'go behind the box left' (its own tHMM still trained), 8 states. The
# paper's own mixture (k-means components, state-indexed f) is
#   experiment=paper dependency=gmm parametrisation=state
defaults:
  - override /data: navigation
  - override /model: generalized
holdout: ["go behind the box left"]
protocol: paper
n_states: 8
paper_figures: true
