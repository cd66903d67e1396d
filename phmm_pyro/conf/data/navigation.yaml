_target_: phmm_pyro.data.make_navigation_dataset
seed: ${seed}
n_per_primitive: 25
