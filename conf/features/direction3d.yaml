# 3-D motions: speed, heading and elevation of the direction of travel in the start frame
# (the heading encoder on x, y, z data), with a shorter smoothing window and a lower
# moving threshold than the planar defaults: the round trip of the 3-D reaching demos
# stays within 1 % of the path length (tests/test_three_d.py).
_target_: phmm_pyro.invariants.InvariantEncoder
features: heading
smoothing: 0.25
moving_fraction: 0.05
ref_distance: 0.03
reference: demo        # demo: each demo's first ref_distance | task: one task-frame direction
task_heading: null      # task: radians (null: the training demos' mean start heading)
