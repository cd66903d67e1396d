"""Vocabulary benchmark: memory, time and state size of the language models by vocabulary size.

    python benchmarks/bench_vocabulary.py out=vocabulary.csv [sizes=[100,1000,10000]]
        [system=false] [system_out=vocabulary_system.csv] [system_limit_gb=8]
        [system_timeout_s=600] [max_iter=N] [language=true]

Part 1 (always): for V words, 10 primitives and sentences of the primitive's name plus 10 of
the V words (each word in two sentences, so 2 V / 10 sentences), fit the latent
motion-language model, the naive one and the bigram model, each on its own: one row per (V,
model) with fit seconds, the peak of the memory NumPy and Python allocate during the fit
(tracemalloc) and the size of the model's state (its arrays' bytes plus its JSON metadata).
Before the sparse bigram counts the bigram's state was a dense (V + 3)^2 table (3.2 MB at
300 words, 33 MB at 1000, 800 MB at 10,000).

Part 2 (``system=true``): the whole :meth:`MotionLanguageSystem.fit` of the default model
(``phmm-train``'s settings, :mod:`default_model`; ``max_iter=N`` caps the tHMMs' EM) and
``save`` on a small navigation dataset (7 primitives x 16 demonstrations) whose sentences
carry V extra words (the primitive's name, then up to 90 of the V words, as a sentence holds
at most 100 words; each word in one sentence or two, and every word used while 90 x 112 >= V),
each V in a fresh process limited to ``system_limit_gb`` of address space and
``system_timeout_s``: fit wall and CPU seconds, peak resident memory of the process and its
growth during the fit and save (getrusage; no tracemalloc here, it slows the fit
several-fold), the model file size, the columns the dependency sees, or why it failed.
Before the dependency left out the words fewer than two demonstrations contain
(``MIN_WORD_DEMOS``) and the file stored the training theta sparse, the file was 74.5 MB at
1012 words (a GMM over one column per word: covariances (8, 1093, 1093)) and a 10,000-word
vocabulary did not train.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from phmm_pyro.evaluation import markdown_table
from phmm_pyro.language import BigramModel, MotionLanguageModel, NaiveBayesLanguageModel

DEFAULTS = {"out": "vocabulary.csv", "sizes": [100, 1000, 10000], "system": False,
            "system_out": "vocabulary_system.csv", "system_limit_gb": 8,
            "system_timeout_s": 600, "max_iter": None, "language": True, "_child": None}


def language_pairs(n_words: int, n_symbols: int = 10, per_sentence: int = 10, seed: int = 0):
    """(symbols, sentences): every one of the ``n_words`` words in two sentences."""
    rng = np.random.default_rng(seed)
    words = np.concatenate([rng.permutation(n_words), rng.permutation(n_words)])
    n_sent = max(len(words) // per_sentence, n_symbols)
    symbols, sentences = [], []
    for i in range(n_sent):
        chunk = words[i * per_sentence:(i + 1) * per_sentence]
        sym = f"primitive {i % n_symbols}"
        symbols.append(sym)
        sentences.append(" ".join([sym.replace(" ", "_"), *(f"w{j}" for j in chunk)]))
    return symbols, sentences


def state_bytes(model) -> int:
    arrays, meta = model.state_dict()
    return int(sum(np.asarray(a).nbytes for a in arrays.values()) + len(json.dumps(meta)))


def measure(fit):
    tracemalloc.start()
    t0 = time.perf_counter()
    model = fit()
    seconds = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return model, seconds, peak


def language_table(sizes) -> pd.DataFrame:
    rows = []
    for v in sizes:
        symbols, sentences = language_pairs(int(v))
        fits = {"latent": lambda a=symbols, b=sentences: MotionLanguageModel(seed=0).fit(a, b),
                "naive": lambda a=symbols, b=sentences: NaiveBayesLanguageModel().fit(a, b),
                "bigram": lambda b=sentences: BigramModel().fit(b)}
        for name, fit in fits.items():
            model, seconds, peak = measure(fit)
            rows.append({"vocabulary": len(model.vocabulary_), "model": name,
                         "sentences": len(sentences), "fit_s": round(seconds, 3),
                         "peak_mb": round(peak / 2**20, 2),
                         "state_mb": round(state_bytes(model) / 2**20, 3)})
            print(rows[-1], flush=True)
    return pd.DataFrame(rows)


def system_dataset(n_words: int, n_per_primitive: int = 16, seed: int = 0):
    """The navigation demonstrations with up to 90 of ``n_words`` extra words per sentence
    (every word used at least once while 90 x 7 x ``n_per_primitive`` >= ``n_words``)."""
    from phmm_pyro.data import Demonstration, DemonstrationSet, make_navigation_dataset

    data = make_navigation_dataset(seed=seed, n_per_primitive=n_per_primitive)
    per = min(90, -(-n_words // len(data)))
    rng = np.random.default_rng(seed)
    words = np.concatenate([rng.permutation(n_words),
                            rng.integers(0, n_words, per * len(data))])[:per * len(data)]
    out = []
    for i, d in enumerate(data):
        extra = " ".join(f"w{j}" for j in words[i * per:(i + 1) * per])
        out.append(Demonstration(d.demo_id, f"{d.sentence} {extra}", d.primitive, d.t, d.pos,
                                 d.env))
    return DemonstrationSet(out)


def system_child(n_words: int, max_iter: int | None = None) -> dict:
    """One full fit of the default model + save in this process (run by
    :func:`system_table`)."""
    import warnings

    from default_model import default_settings

    from phmm_pyro.system import MotionLanguageSystem

    data = system_dataset(n_words)
    settings = default_settings()
    if max_iter is not None:
        settings["thmm_kwargs"]["max_iter"] = int(max_iter)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # EM convergence
        t0, c0 = time.perf_counter(), time.process_time()
        system = MotionLanguageSystem.fit(data, **settings)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    with tempfile.TemporaryDirectory() as tmp:
        path = system.save(os.path.join(tmp, "model.safetensors"))
        size = os.path.getsize(path)
    dep = next(iter(system.library.phmms.values())).dependency
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"vocabulary": len(system.library.vocabulary), "fit_s": round(seconds, 2),
            "fit_cpu_s": round(cpu, 2), "peak_rss_mb": round(rss / 1024, 1),
            "rss_growth_mb": round((rss - rss0) / 1024, 1), "file_mb": round(size / 2**20, 3),
            "theta": len(system.library.theta_names), "dependency_theta": int(dep.n_theta_),
            "status": "ok"}


def system_table(sizes, limit_gb: float, timeout_s: float, max_iter=None) -> pd.DataFrame:
    rows = []
    for v in sizes:
        limit = int(limit_gb * 2**30)

        def cap(limit=limit):
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

        try:
            extra = [] if max_iter is None else [f"max_iter={int(max_iter)}"]
            proc = subprocess.run([sys.executable, __file__, f"_child={int(v)}", *extra],
                                  capture_output=True, text=True, timeout=timeout_s,
                                  preexec_fn=cap)
            lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
            row = json.loads(lines[-1]) if proc.returncode == 0 and lines else {
                "vocabulary": int(v), "status": f"failed (exit {proc.returncode}): "
                + (proc.stderr.strip().splitlines() or ["?"])[-1][:120]}
        except subprocess.TimeoutExpired:
            row = {"vocabulary": int(v), "status": f"timeout after {timeout_s:g} s"}
        rows.append(row)
        print(row, flush=True)
    return pd.DataFrame(rows)


def main():
    cfg = OmegaConf.merge(OmegaConf.create(DEFAULTS), OmegaConf.from_cli())
    if cfg._child is not None:
        print(json.dumps(system_child(int(cfg._child), cfg.max_iter)))
        return
    if cfg.language:
        table = language_table(list(cfg.sizes))
        table.to_csv(cfg.out, index=False)
        print(markdown_table(table))
    if cfg.system:
        st = system_table(list(cfg.sizes), float(cfg.system_limit_gb),
                          float(cfg.system_timeout_s), cfg.max_iter)
        st.to_csv(cfg.system_out, index=False)
        print(markdown_table(st))


if __name__ == "__main__":
    main()
