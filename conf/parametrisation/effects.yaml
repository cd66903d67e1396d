# @package phmm
# A few effect coordinates shared by every primitive, measured on each demo against the
# trained model's profile on a common phase grid: log duration ratio, log speed gain and
# the gain of each signed feature (of tan(heading), the lateral slope, with heading
# features); the primitive's own trained parameters are the loadings.
parametrisation: effects
