# The navigation scenario with 'go behind the box left' taught from three plain
# demonstrations (no adverb, box 2); the other primitives complete (experiment=new_primitive).
_target_: phmm_pyro.library.few_demo_dataset
dataset:
  _target_: phmm_pyro.data.make_navigation_dataset
  seed: ${seed}
  n_per_primitive: 25
primitive: go behind the box left
n_demos: 3
env:
  box_size: 2.0
