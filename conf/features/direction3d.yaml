# 3-D motions: speed, heading and elevation of the direction of travel in the start frame
# (the heading encoder on x, y, z data), with a shorter smoothing window and a lower
# moving threshold than the planar defaults: the round trip of the 3-D reaching demos
# stays within 1 % of the path length (tests/test_three_d.py). branch_distance: each step's
# heading takes the whole turn of the heading of 2 cm chords, so the noisy directions of the
# slow start and end cannot leave a demo's heading 2 pi off (a 5 % threshold alone did on a
# third of the reach3d demos, and 'reach forward' came out 44 % off); decoding is unchanged.
_target_: phmm_pyro.invariants.InvariantEncoder
features: heading
smoothing: 0.25
moving_fraction: 0.05
ref_distance: 0.03
branch_distance: 0.02
reference: demo        # demo: each demo's first ref_distance | task: one task-frame direction
task_heading: null      # task: radians (null: the training demos' mean start heading)
