# Task-space coordinates as the HMM's features (any dimension; no invariance).
_target_: phmm_pyro.invariants.PositionEncoder
features: position
smoothing: null
