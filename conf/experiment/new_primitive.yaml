# @package _global_
# The few-demo protocol: a new primitive ('go behind the box left') taught from its three
# plain demonstrations (no adverb, box 2) while the six others are complete. It is held out
# of the shared dependency model, so fast / slow and the box size reach it only through the
# effects learnt on the other primitives (README, "parametric tHMM").
#   python scripts/train.py experiment=new_primitive [seed=1]
defaults:
  - override /data: navigation_new_primitive
  - override /model: generalized
holdout: ["go behind the box left"]
protocol: new_primitive
n_states: 8
