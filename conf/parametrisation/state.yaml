# @package phmm
# f indexed by state, additive (the first implementation): log state durations, means and
# covariances of each state. Shared across primitives it assumes that state i means the
# same phase of motion in every primitive, and mirrored primitives cancel.
parametrisation: state
