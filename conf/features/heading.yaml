_target_: phmm_pyro.invariants.InvariantEncoder
features: heading
smoothing: 0.5
moving_fraction: 0.2
ref_distance: 0.03
reference: demo        # demo: each demo's first ref_distance | task: one task-frame direction (better on navigation, 2x worse on LASA: README)
task_heading: null      # task: radians (null: the training demos' mean start heading)
