_target_: phmm_pyro.dependency.GMMDependency
_partial_: true
n_components: 8
reg: 0.1
max_iter: 200
seed: ${seed}
