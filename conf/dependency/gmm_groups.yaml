# A GMM over [f, theta] with one component per training primitive (fitted on its own
# samples, max_iter EM refinements after): a query borrows the effects of the primitives
# whose theta, naming words included, is closest; the same on every seed.
_target_: phmm_pyro.dependency.GMMDependency
_partial_: true
init: groups
n_components: 8      # unused with init=groups (one component per primitive)
reg: 0.1
max_iter: 0
seed: ${seed}
