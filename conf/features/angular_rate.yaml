_target_: phmm_pyro.invariants.InvariantEncoder
features: angular_rate
smoothing: 0.5
moving_fraction: 0.2
ref_distance: 0.03
reference: demo        # demo: each demo's first ref_distance | task: one task-frame direction
task_heading: null      # task: radians (null: the training demos' mean start heading)
