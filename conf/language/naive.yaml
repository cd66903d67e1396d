_target_: phmm_pyro.language.NaiveBayesLanguageModel
_partial_: true
alpha: 0.1
