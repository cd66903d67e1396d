_target_: phmm_pyro.dependency.LinearDependency
_partial_: true
alpha: 0.001
