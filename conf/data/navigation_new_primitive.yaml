# The navigation scenario with 'go behind the box left' taught from three plain
# demonstrations (no adverb, box 2); the other primitives complete (experiment=new_primitive).
_target_: phmm_pyro.scenarios.NavigationScenario
seed: ${seed}
n_per_primitive: 25
few_demo:
  primitive: go behind the box left
  n_demos: 3
  env:
    box_size: 2.0
