_target_: phmm_pyro.language.MotionLanguageModel
_partial_: true
n_latent: null          # null: one latent state per primitive
n_restarts: 5
seed: ${seed}
