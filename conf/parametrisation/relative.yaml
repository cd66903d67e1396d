# @package phmm
# f indexed by state, in relative units: log duration ratios, log speed gains, gains on the
# magnitude of signed features (mirrored primitives agree), covariances in the primitive's
# own spread.
parametrisation: relative
