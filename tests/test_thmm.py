"""The tHMM: exact likelihood (brute force, Pyro trace, hmmlearn), EM-MAP behaviour,
degenerate data, generation and real-data recognition."""

import itertools
import warnings

import numpy as np
import pytest
import torch

from phmm_pyro import TimeBasedHMM, fit_thmms
from phmm_pyro.data import load_lasa
from phmm_pyro.invariants import InvariantEncoder
from phmm_pyro.models import ConvergenceWarning, left_to_right_mask
from phmm_pyro.ops import mvn_log_prob


def demo_sequences(navigation, primitive, features="heading"):
    enc = InvariantEncoder(features)
    out = []
    for d in navigation.by_primitive(primitive):
        z = enc.encode(d.t, d.xy)
        out.append(np.column_stack([d.t, z.values]))
    return out


@pytest.fixture(scope="module")
def turn_left(navigation):
    return demo_sequences(navigation, "turn left")


@pytest.fixture(scope="module")
def fitted(turn_left):
    return TimeBasedHMM(n_states=6, max_iter=40).fit(turn_left)


def quiet_fit(model, seqs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return model.fit(seqs)


# Exact likelihood ---------------------------------------------------------------------------


def brute_force_thmm(model, seq):
    """Sum over every left-to-right state path: start in state 1, end in state N, the last
    state's stay a_NN^(d-1) and exit (1 - a_NN) included."""
    p = model.params_
    x = model.transform(seq)
    N, T = model.n_states, x.shape[0]
    emis = torch.logsumexp(torch.log(p.weights)[None] + mvn_log_prob(
        x[:, None, None, :], p.means[None], p.covs[None]), -1)  # (T, N)
    A = p.trans
    terms = []
    for path in itertools.product(range(N), repeat=T):
        if path[0] != 0 or path[-1] != N - 1:
            continue
        if any(b not in (a, a + 1) for a, b in zip(path, path[1:], strict=False)):
            continue
        lp = emis[0, 0]
        for t in range(1, T):
            lp = lp + torch.log(A[path[t - 1], path[t]]) + emis[t, path[t]]
        lp = lp + torch.log1p(-A[N - 1, N - 1])
        terms.append(lp)
    return float(torch.logsumexp(torch.stack(terms), 0))


@pytest.mark.parametrize("N,T", [(1, 4), (2, 5), (3, 6), (4, 6), (4, 4)])
def test_score_equals_brute_force(N, T, rng):
    seqs = [np.column_stack([np.arange(T) * 0.1, rng.normal(size=(T, 2)).cumsum(0)])
            for _ in range(3)]
    model = quiet_fit(TimeBasedHMM(n_states=N, max_iter=5), seqs)
    for s in seqs:
        assert model.score(s) == pytest.approx(brute_force_thmm(model, s), rel=1e-10)
    # The Viterbi path is the best of the same paths, and is a valid left-to-right path.
    path = model.predict(seqs[0])
    assert path[0] == 0 and path[-1] == N - 1 and set(np.diff(path)) <= {0, 1}


def test_pyro_trace_log_prob_matches_score(fitted, turn_left):
    import pyro
    from pyro import poutine

    seq = turn_left[3]
    x = fitted.transform(seq)

    def model():
        pyro.sample("obs", fitted.distribution(), obs=x)

    trace = poutine.trace(model).get_trace()
    trace.compute_log_prob()
    assert float(trace.nodes["obs"]["log_prob_sum"]) == pytest.approx(fitted.score(seq),
                                                                      rel=1e-10)


def test_posterior_methods_agree(fitted, turn_left):
    fast = fitted.posterior(turn_left[0], "fast")
    ref = fitted.posterior(turn_left[0], "discrete_hmm")
    torch.testing.assert_close(fast.log_likelihood, ref.log_likelihood, rtol=1e-10, atol=0)
    torch.testing.assert_close(fast.gamma, ref.gamma, rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(fast.gamma[0].sum(-1), torch.ones(len(turn_left[0]),
                                                                 dtype=torch.float64))


def test_score_equals_hmmlearn(turn_left):
    from hmmlearn.hmm import GaussianHMM

    model = quiet_fit(TimeBasedHMM(n_states=5, end_state=False, max_iter=10), turn_left)
    p = model.params_.numpy()
    ref = GaussianHMM(n_components=5, covariance_type="full", init_params="", params="")
    ref.startprob_ = np.eye(5)[0]
    ref.transmat_ = p["trans"]
    ref.means_ = p["means"][:, 0]
    ref.covars_ = p["covs"][:, 0]
    for s in turn_left[:5]:
        assert model.score(s) == pytest.approx(ref.score(s), rel=1e-9)


# EM-MAP -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("time_axis", ["absolute", "phase"])
@pytest.mark.parametrize("K", [1, 2])
def test_em_monotone_and_forbidden_transitions_zero(turn_left, time_axis, K):
    model = quiet_fit(TimeBasedHMM(n_states=6, n_components=K, time_axis=time_axis,
                                   transition_prior=2.0, max_iter=25, tol=0), turn_left)
    h = np.array(model.history_)
    assert len(h) >= 20 and np.all(np.isfinite(h))
    assert np.all(np.diff(h) >= -1e-8 * np.abs(h[1:])), np.diff(h).min()
    assert h[-1] > h[0]
    trans = model.params_.trans
    forbidden = ~left_to_right_mask(6)
    assert torch.all(trans[forbidden] == 0)
    assert torch.all(trans[~forbidden] > 0)
    torch.testing.assert_close(model.params_.weights.sum(-1), torch.ones(6, dtype=torch.float64))


def test_mle_expected_duration_equals_mean_training_duration(turn_left):
    """With MLE transitions the geometric durations of a left-to-right chain with an exit
    reproduce the mean number of samples exactly (a property of the end-state model)."""
    model = quiet_fit(TimeBasedHMM(n_states=6, transition_prior=1.0, max_iter=30), turn_left)
    assert model.expected_duration() == pytest.approx(np.mean(model.durations_), rel=1e-6)
    # ... and the states are ordered in time, left to right.
    assert torch.all(torch.diff(model.params_.means[:, 0, 0]) > 0)


def test_batched_fit_equals_separate_fits(navigation):
    seqs = {p: demo_sequences(navigation, p)[:6] for p in ("turn left", "go straight")}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        both = fit_thmms(seqs, n_states=4, max_iter=8, tol=0)
    for name, s in seqs.items():
        alone = quiet_fit(TimeBasedHMM(n_states=4, max_iter=8, tol=0), s)
        for a, b in zip(both[name].params_, alone.params_, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)
        assert both[name].history_ == pytest.approx(alone.history_, rel=1e-12)


def test_deterministic(turn_left):
    a = quiet_fit(TimeBasedHMM(n_states=5, max_iter=10), turn_left)
    b = quiet_fit(TimeBasedHMM(n_states=5, max_iter=10), turn_left)
    for x, y in zip(a.params_, b.params_, strict=True):
        assert torch.equal(x, y)


def _t(n, dt=0.02):
    return np.arange(n) * dt


DEGENERATE = {
    "constant demo": lambda s: [np.column_stack([_t(50), np.ones((50, 2))])],
    "constant among others": lambda s: s[:3] + [np.column_stack([_t(80), np.zeros((80, 2))])],
    "duplicated demos": lambda s: [s[0]] * 4,
    "single demo": lambda s: [s[1]],
    "exactly n_states samples": lambda s: s[:3] + [s[0][:: len(s[0]) // 6 + 1][:6]],
}


@pytest.mark.parametrize("case", list(DEGENERATE))
def test_degenerate_data_no_nan(turn_left, case):
    seqs = DEGENERATE[case](turn_left)
    model = quiet_fit(TimeBasedHMM(n_states=6, max_iter=15), seqs)
    for p in model.params_:
        assert torch.isfinite(p).all()
    h = np.array(model.history_)
    assert np.all(np.isfinite(h)) and np.all(np.diff(h) >= -1e-8 * np.abs(h[1:]))
    assert np.all(np.isfinite(model.score_samples(seqs)))
    t, mean, cov = model.generate()
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))


def test_bad_sequences_rejected(turn_left):
    with pytest.raises(ValueError, match=r"sequences\[1\]: has 5 samples, fewer than n_states=6"):
        TimeBasedHMM(n_states=6).fit([turn_left[0], turn_left[0][:5]])
    bad = turn_left[0].copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        TimeBasedHMM(n_states=6).fit([bad])
    with pytest.raises(ValueError, match="strictly increasing"):
        TimeBasedHMM(n_states=2).fit([np.array([[0, 1.0], [0, 2.0], [1, 3.0]])])
    with pytest.raises(ValueError, match="time_axis"):
        TimeBasedHMM(time_axis="warped").fit(turn_left)
    with pytest.raises(RuntimeError, match="not fitted"):
        TimeBasedHMM().score(turn_left[0])


# Generation ---------------------------------------------------------------------------------


@pytest.mark.parametrize("time_axis", ["absolute", "phase"])
def test_generation_from_one_noiseless_demo_reproduces_it(time_axis):
    from phmm_pyro.data import ground_truth

    enc = InvariantEncoder("heading", smoothing=None, moving_fraction=0.0)
    t, xy = ground_truth("go behind the box left", None, 2.0)
    z = enc.encode(t, xy)
    seq = np.column_stack([t, z.values])
    model = quiet_fit(TimeBasedHMM(n_states=20, time_axis=time_axis, max_iter=30), [seq])
    gt, mean, cov = model.generate(duration=t[-1])
    assert gt.shape == t.shape and mean.shape == (len(t), 2) and cov.shape == (len(t), 2, 2)
    back = enc.decode(gt, mean[:, 0], mean[:, 1], z.start)
    length = np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
    err = np.linalg.norm(back - xy, axis=1).max()
    assert err < 0.03 * length, err
    assert model.expected_duration() == pytest.approx(t[-1], rel=0.05)
    # the forward-variable weighting generates a close motion too
    _, mean_f, _ = model.generate(duration=t[-1], weighting="forward")
    back_f = enc.decode(gt, mean_f[:, 0], mean_f[:, 1], z.start)
    assert np.linalg.norm(back_f - xy, axis=1).max() < 0.05 * length


def test_generate_bad_duration(fitted):
    with pytest.raises(ValueError, match="duration"):
        fitted.generate(duration=-1.0)
    with pytest.raises(ValueError, match="weighting"):
        fitted.generate(weighting="nearest")


# Real data ------------------------------------------------------------------------------------

LASA_SUBSET = ["Angle", "CShape", "GShape", "Sine", "Snake", "WShape", "Zshape", "Leaf_2"]


def lasa_sequences(shapes, subsample=5):
    data = load_lasa(shapes, subsample=subsample)
    return {s: [np.column_stack([d.t, d.xy * 100]) for d in data.by_primitive(s)]
            for s in shapes}


def test_lasa_leave_one_out_recognition():
    """One tHMM per shape on raw positions (cm); each held-out demo is recognised by the
    highest likelihood across shapes. All folds are fitted in one batched EM."""
    seqs = lasa_sequences(LASA_SUBSET)
    correct = total = 0
    for k in range(7):
        train = {s: [x for i, x in enumerate(v) if i != k] for s, v in seqs.items()}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            models = fit_thmms(train, n_states=8, time_axis="phase", max_iter=30)
        for s, v in seqs.items():
            scores = {name: m.score(v[k]) for name, m in models.items()}
            correct += max(scores, key=scores.get) == s
            total += 1
    assert total == 7 * len(LASA_SUBSET)  # every fold scored every shape
    assert correct / total >= 0.9, f"{correct}/{total}"


def test_filter_takes_any_prefix_whatever_the_duration(fitted, turn_left):
    """Issue 19: a distribution built with duration=T filters prefixes of any length, the
    same posteriors as one built without; an independent dense forward pass agrees; the
    filter is differentiable; ``to`` moves the parameters; a dense chain is refused."""
    x = fitted.transform(turn_left[0])
    free = fitted.distribution()
    fixed = fitted.distribution(duration=len(x))
    p = fitted.params_
    emis = torch.logsumexp(torch.log(p.weights)[None] + mvn_log_prob(
        x[:, None, None, :], p.means[None], p.covs[None]), -1)  # (T, N)
    la = torch.full((p.n_states,), -torch.inf, dtype=x.dtype)
    la[0] = 0.0
    la = la + emis[0]
    ref = [torch.softmax(la, -1)]
    for t in range(1, len(x)):
        la = torch.logsumexp(la[:, None] + torch.log(p.trans), 0) + emis[t]
        ref.append(torch.softmax(la, -1))
    for t in (1, 7, len(x) // 2, len(x)):
        torch.testing.assert_close(fixed.filter(x[:t]).probs, free.filter(x[:t]).probs)
        torch.testing.assert_close(fixed.filter(x[:t]).probs, ref[t - 1], rtol=1e-9,
                                   atol=1e-12)
    with pytest.raises(ValueError, match="samples"):
        fixed.log_prob(x[:7])  # log_prob still needs the declared duration
    means = p.means.clone().requires_grad_()
    d = fitted.distribution(params=p._replace(means=means))
    d.filter(x[:20]).probs[-1].backward()
    assert means.grad is not None and torch.isfinite(means.grad).all()
    moved = fixed.to("meta")
    assert moved.params.means.device.type == "meta" and moved.duration == len(x)
    dense = p._replace(trans=torch.full_like(p.trans, 1.0 / p.n_states))
    with pytest.raises(ValueError, match="left-to-right"):
        fitted.distribution(params=dense).filter(x[:5])
