_target_: phmm_pyro.language.MotionLanguageModel
_partial_: true
n_latent: 8
n_restarts: 5
seed: ${seed}
