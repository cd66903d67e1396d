_target_: phmm_pyro.invariants.InvariantEncoder
features: heading
smoothing: 0.5
moving_fraction: 0.2
ref_distance: 0.03
