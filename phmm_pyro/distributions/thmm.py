"""The tHMM as a ``pyro.distributions`` hidden Markov model over whole observation sequences.

A subclass of :class:`pyro.distributions.hmm.HiddenMarkovModel` whose likelihood is computed
by :class:`pyro.distributions.DiscreteHMM` (a parallel scan over time) in the textbook
convention, with the Gaussian-mixture emissions and the end-state factors as per-state
log-factors (see :mod:`phmm_pyro.ops.thmm` for why the exit never enters the matrix).
"""

from __future__ import annotations

import math

import torch
from pyro.distributions import Categorical, DiscreteHMM, Unit, constraints
from pyro.distributions.hmm import HiddenMarkovModel

from ..ops.chain import stay_of
from ..ops.hmm import filter_start, filter_step
from ..ops.thmm import THMMParams, hmm_factors, left_to_right_mask

__all__ = ["TimeBasedHMMDistribution"]


class TimeBasedHMMDistribution(HiddenMarkovModel):
    r"""Time-based left-to-right HMM over sequences ``o_{1:T}``, ``o_t = [tau_t, features_t]``.

    .. math::
        p(o_{1:T}) = \sum_{s_{1:T}} [s_1 = 1] \prod_{t>1} a_{s_{t-1} s_t}
        \prod_t \sum_k w_{s_t k} N(o_t | \mu_{s_t k}, \Sigma_{s_t k}) \cdot e(s_T)

    with ``e(N) = 1 - a_NN`` and ``e(i) = 0`` otherwise when ``end_state`` (the path ends in
    the last state and leaves it after the final sample), ``e = 1`` without end state (the
    last state is absorbing). This is exactly :meth:`TimeBasedHMM.score
    <phmm_pyro.models.TimeBasedHMM.score>`.

    Parameters
    ----------
    params : THMMParams
        ``trans`` of shape ``batch_shape + (N, N)`` (one model per batch element), ``weights``
        ``batch_shape + (N, K)``, ``means`` ``batch_shape + (N, K, D)``, ``covs``
        ``batch_shape + (N, K, D, D)``. Observations live in the model's time axis (use
        ``TimeBasedHMM.transform``).
    end_state : bool
    duration : int, optional
        Number of samples T. Given, ``event_shape == (T, D)`` and :meth:`sample` draws
        sequences of that length; otherwise ``event_shape == (1, D)`` (Pyro's convention for
        a homogeneous HMM of unknown duration: :meth:`log_prob` takes any T) and
        :meth:`sample` draws the length from the model too.
    lengths : LongTensor, optional
        Real lengths of padded values (broadcast against the value's batch shape):
        steps past ``lengths`` are ignored by :meth:`log_prob` (ragged batches).

    Notes
    -----
    ``sample`` follows the tHMM's own generative semantics: the chain starts in state 1,
    moves left to right, and (with ``end_state``) its path is drawn conditionally on leaving
    the last state right after sample T (backward messages, then forward sampling);
    observations, the time channel included, are drawn from each state's mixture.
    """

    arg_constraints = {}
    support = constraints.independent(constraints.real, 2)
    has_rsample = False

    def __init__(self, params: THMMParams, end_state: bool = True, duration: int | None = None,
                 lengths=None, validate_args=None):
        if params.trans.dim() < 2 or params.trans.shape[-1] != params.trans.shape[-2]:
            raise ValueError(f"expected trans of shape (..., N, N), got "
                             f"{tuple(params.trans.shape)}")
        N = params.trans.shape[-1]
        batch_shape = params.trans.shape[:-2]
        if params.means.dim() < 3 or params.means.shape[-3] != N:
            raise ValueError(f"expected means of shape (..., {N}, K, D), got "
                             f"{tuple(params.means.shape)}")
        K, D = params.means.shape[-2:]
        for name, shape in (("weights", (N, K)), ("covs", (N, K, D, D))):
            got = tuple(getattr(params, name).shape[-len(shape):])
            if got != shape:
                raise ValueError(f"expected {name} of shape (..., {shape}), got {got}")
        if duration is not None:
            duration = int(duration)
            if duration < (N if end_state else 1):
                raise ValueError(f"duration={duration} is shorter than the {N} states a "
                                 "left-to-right path with an end state must visit")
        self.params = THMMParams(*(p.expand(*batch_shape, *p.shape[-k:]) for p, k in
                                   zip(params, (2, 2, 3, 4), strict=True)))
        self.end_state = bool(end_state)
        self.lengths = None if lengths is None else torch.as_tensor(lengths)
        event_shape = torch.Size((duration if duration is not None else 1, D))
        super().__init__(duration, batch_shape, event_shape, validate_args=validate_args)

    @property
    def n_states(self) -> int:
        return self.params.trans.shape[-1]

    def expand(self, batch_shape, _instance=None):
        batch_shape = torch.Size(batch_shape)
        p = THMMParams(*(q.expand(*batch_shape, *q.shape[len(self.batch_shape):])
                         for q in self.params))
        return TimeBasedHMMDistribution(p, self.end_state, self.duration, self.lengths,
                                        validate_args=False)

    # Factors -------------------------------------------------------------------------------
    def _flat(self, value, terminal=True, any_length=False, end_state=None):
        """Factors of the textbook recursion with everything flattened to B sequences
        (``end_state=False``: the emissions alone, for the filter)."""
        D = self.params.means.shape[-1]
        if value.dim() < 2 or value.shape[-1] != D:
            raise ValueError(f"expected value of shape (..., T, {D}), got {tuple(value.shape)}")
        if value.shape[-2] < 1:
            raise ValueError("expected at least one sample")
        if not any_length and self.duration is not None and value.shape[-2] != self.duration:
            raise ValueError(f"expected value with T={self.duration} samples (event_shape "
                             f"{tuple(self.event_shape)}), got {value.shape[-2]}")
        batch = torch.broadcast_shapes(value.shape[:-2], self.batch_shape)
        T = value.shape[-2]
        x = value.to(self.params.means.dtype).expand(*batch, T, D).reshape(-1, T, D)
        B = x.shape[0]
        p = THMMParams(*(q.expand(*batch, *q.shape[len(self.batch_shape):])
                         .reshape(B, *q.shape[len(self.batch_shape):]) for q in self.params))
        if self.lengths is None:
            lengths = torch.full((B,), T, dtype=torch.long, device=x.device)
        else:
            lengths = self.lengths.to(x.device).expand(batch).reshape(B).long()
            if int(lengths.min()) < 1 or int(lengths.max()) > T:
                raise ValueError(f"lengths must lie in [1, {T}], got "
                                 f"{int(lengths.min())}..{int(lengths.max())}")
        log_init, log_trans, log_factors, offset, _ = hmm_factors(
            p, x, lengths, self.end_state if end_state is None else end_state,
            terminal=terminal)
        return batch, p, log_init, log_trans, log_factors, offset

    @staticmethod
    def _discrete_hmm(log_init, log_trans, log_factors):
        # Pyro applies one transition before the first observation: put the initial
        # distribution in every row of the time-0 matrix (docs/design.md section 5).
        B, T, N = log_factors.shape
        trans = log_trans[:, None].expand(B, T, N, N).clone()
        trans[:, 0] = log_init[:, None, :].expand(B, N, N)
        return DiscreteHMM(torch.zeros(B, N, dtype=log_factors.dtype,
                                       device=log_factors.device), trans,
                           Unit(log_factor=log_factors))

    # Distribution API ----------------------------------------------------------------------
    def log_prob(self, value):
        """``log p(o_{1:T})``, shape ``broadcast(value.shape[:-2], batch_shape)``."""
        batch, _, log_init, log_trans, log_factors, offset = self._flat(value)
        B, T, _ = log_factors.shape
        hmm = self._discrete_hmm(log_init, log_trans, log_factors)
        lp = hmm.log_prob(log_factors.new_empty(B, T, 0)) + offset
        return lp.reshape(batch)

    def filter(self, value, every_step: bool = False):
        """Posterior over the state after a prefix ``value`` (..., T, D) of a sequence.

        ``P(s_T | o_{1:T})``: the normalised forward variable at the last step, the prefix
        possibly going on (no exit factor at T). Any prefix length T >= 1 is allowed,
        whatever ``duration`` the distribution was built with. The recursion is
        :func:`~phmm_pyro.ops.hmm.filter_step` over the left-to-right chain (the step the
        online recognizer runs), in log space and differentiable. Returns a
        :class:`pyro.distributions.Categorical` of batch shape
        ``broadcast(value.shape[:-2], batch_shape)``; ``every_step=True`` returns instead
        the probabilities ``P(s_t | o_{1:t})`` for every t, shape ``batch + (T, N)``.
        """
        if self.lengths is not None:
            raise ValueError("filter takes whole prefixes; build the distribution without "
                             "lengths")
        batch, p, _, _, log_factors, _ = self._flat(value, terminal=False, any_length=True,
                                                    end_state=False)
        N = self.n_states
        band = left_to_right_mask(N, p.trans.device)
        if bool((p.trans.masked_fill(band, 0.0) != 0).any()):
            raise ValueError("filter needs a left-to-right chain (transitions only to the "
                             "same or the next state)")
        stay = stay_of(p.trans)  # the chain's own: a_NN is the last state's stay
        log_stay = torch.log(stay)
        log_move = torch.log(torch.diagonal(p.trans, offset=1, dim1=-2, dim2=-1))
        la = filter_start(log_factors[:, 0])
        out = [torch.softmax(la, -1)] if every_step else None
        for t in range(1, log_factors.shape[1]):
            la = filter_step(la, log_stay, log_move, log_factors[:, t])
            la = la - torch.logsumexp(la, -1, keepdim=True)
            if every_step:
                out.append(torch.softmax(la, -1))
        if every_step:
            return torch.stack(out, 1).reshape(*batch, log_factors.shape[1], N)
        return Categorical(logits=(la - torch.logsumexp(la, -1, keepdim=True)).reshape(
            *batch, N))

    def to(self, device) -> TimeBasedHMMDistribution:
        """The same distribution with its parameters (and lengths) on ``device``."""
        lengths = None if self.lengths is None else self.lengths.to(device)
        return TimeBasedHMMDistribution(self.params.to(device), self.end_state, self.duration,
                                        lengths, validate_args=False)

    @torch.no_grad()
    def sample_states(self, sample_shape=()):
        """State paths, ``sample_shape + batch_shape + (T,)`` (requires ``duration``).

        With ``end_state`` the path is conditioned on leaving the last state right after
        sample T (it ends in state N); without, the last state is absorbing.
        """
        if self.duration is None:
            raise ValueError("sample_states needs a distribution built with duration=T")
        T, N = self.duration, self.n_states
        shape = torch.Size(sample_shape) + self.batch_shape
        trans = self.params.trans
        dev, dt = trans.device, trans.dtype
        log_a = torch.log(trans)  # batch + (N, N), the chain's own (sub-stochastic) matrix
        if self.end_state:
            log_end = torch.full((*self.batch_shape, N), -math.inf, dtype=dt, device=dev)
            log_end[..., N - 1] = torch.log1p(-trans[..., N - 1, N - 1])
        else:
            log_end = torch.zeros(*self.batch_shape, N, dtype=dt, device=dev)
        # Backward messages log beta_t(i) = log P(end at T | s_t = i).
        betas = [log_end]
        for _ in range(T - 1):
            betas.append(torch.logsumexp(log_a + betas[-1][..., None, :], -1))
        betas.reverse()
        if not torch.isfinite(betas[0][..., 0]).all():
            raise ValueError(f"no left-to-right path of {T} samples ends in the last state")
        s = torch.zeros(shape, dtype=torch.long, device=dev)
        path = [s]
        for t in range(1, T):
            rows = torch.gather(log_a.expand(*shape, N, N), -2,
                                s[..., None, None].expand(*shape, 1, N))[..., 0, :]
            s = Categorical(logits=rows + betas[t].expand(*shape, N)).sample()
            path.append(s)
        return torch.stack(path, -1)

    @torch.no_grad()
    def sample_emissions(self, states):
        """Observations for state paths ``states`` (``sample_shape + batch_shape + (T,)``)."""
        p = self.params
        shape = states.shape  # S + batch + (T,)
        lead = shape[:-1]
        N, K, D = p.means.shape[-3:]

        def gather(q, tail):
            q = q.expand(*lead, *q.shape[len(self.batch_shape):])
            idx = states.reshape(*states.shape, *([1] * len(tail))).expand(*states.shape, *tail)
            return torch.gather(q, len(lead), idx)

        if K == 1:
            k = torch.zeros_like(states)
        else:
            k = Categorical(probs=gather(p.weights, (K,))).sample()  # S + batch + (T,)
        mu = gather(p.means, (K, D))
        if getattr(self, "_chol", None) is None:
            self._chol = torch.linalg.cholesky(p.covs)
        chol = gather(self._chol, (K, D, D))
        mu = torch.gather(mu, -2, k[..., None, None].expand(*k.shape, 1, D))[..., 0, :]
        chol = torch.gather(chol, -3, k[..., None, None, None].expand(*k.shape, 1, D, D))[
            ..., 0, :, :]
        z = torch.randn(*k.shape, D, dtype=mu.dtype, device=mu.device)
        return mu + (chol @ z[..., None])[..., 0]

    @torch.no_grad()
    def sample(self, sample_shape=()):
        """Observation sequences, ``sample_shape + batch_shape + (T, D)``.

        Without ``duration`` the length is drawn from the model as well (each state's
        duration geometric with its stay probability, the last one's exit included): then
        one sequence of one model is drawn (``sample_shape == ()``, no batch), of shape
        (T, D) with T random.
        """
        if self.duration is not None:
            return self.sample_emissions(self.sample_states(sample_shape))
        return self.sample_with_states(sample_shape)[1]

    @torch.no_grad()
    def sample_with_states(self, sample_shape=()):
        """``(states, observations)``; see :meth:`sample`."""
        if self.duration is not None:
            states = self.sample_states(sample_shape)
            return states, self.sample_emissions(states)
        if tuple(sample_shape) or tuple(self.batch_shape):
            raise ValueError("without duration the sampled length is random: draw one "
                             "sequence of one model at a time, or build the distribution "
                             "with duration=T")
        if not self.end_state:
            raise ValueError("without an end state the last state never ends; pass "
                             "duration=T")
        stay = torch.diagonal(self.params.trans)
        # The chain itself: from state i, stay with a_ii, else move on (the last state's move
        # is the exit), so the number of stays in state i is geometric.
        stays = torch.distributions.Geometric(probs=1.0 - stay).sample().long()
        states = torch.tensor([i for i, n in enumerate(stays.tolist()) for _ in range(n + 1)],
                              device=stay.device)
        return states, self.sample_emissions(states)
