_target_: phmm_pyro.dependency.NoDependency
_partial_: true
