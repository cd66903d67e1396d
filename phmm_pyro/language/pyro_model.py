"""Sentences sampled from a fitted motion-language model's generative Pyro program."""

from __future__ import annotations

import pyro
import torch

__all__ = ["sample_sentences"]


def sample_sentences(lm, symbol: str, n_sentences: int = 5, n_words: int = 5,
                     seed: int = 0) -> list[str]:
    """``n_sentences`` sentences of ``n_words`` words for the motion primitive ``symbol``,
    drawn by ``pyro.infer.Predictive`` from ``lm.pyro_model`` at the fitted tables (the
    site ``word``; the model is a bag of words, so the order carries no meaning)."""
    from pyro.infer import Predictive

    lm._check_fitted()
    if symbol not in lm.symbols_:
        raise ValueError(f"unknown symbol {symbol!r}; the model knows {list(lm.symbols_)}")
    post = {"p_latent_given_symbol": torch.as_tensor(lm.p_latent_given_symbol_)[None],
            "p_word_given_latent": torch.as_tensor(lm.p_word_given_latent_)[None]}
    pyro.set_rng_seed(int(seed))
    words = Predictive(lm.pyro_model, posterior_samples=post, return_sites=["word"])(
        [symbol] * int(n_sentences), None, int(n_words))["word"][0]
    vocab = list(lm.vocabulary_.words)
    rows = words.reshape(int(n_sentences), int(n_words)).tolist()
    return [" ".join(vocab[i] for i in row) for row in rows]
