"""The tHMM as a ``pyro.distributions`` hidden Markov model over whole observation sequences.

A subclass of :class:`pyro.distributions.hmm.HiddenMarkovModel` whose likelihood is the
textbook recursion's, :func:`~phmm_pyro.ops.partition.log_partition` (exact whatever the
range of the emissions, differentiable), with the Gaussian-mixture emissions and the
end-state factors as per-state log-factors (see :mod:`phmm_pyro.ops.thmm` for why the exit
never enters the matrix). Pyro's ``DiscreteHMM`` is not used for it: its parallel scan
underflows on a curvature spike (``-inf``, or hundreds of nats too low; see
:mod:`phmm_pyro.ops.partition`).
"""

from __future__ import annotations

import torch
from pyro.distributions import Categorical, constraints
from pyro.distributions.hmm import HiddenMarkovModel

from ..ops.chain import stay_of
from ..ops.hmm import filter_start, filter_step
from ..ops.partition import log_partition
from ..ops.thmm import THMMParams, hmm_factors, left_to_right_mask
from .paths import backward_messages, emissions_for_paths, path_moments, state_marginals

__all__ = ["TimeBasedHMMDistribution"]


class _TransitionRows(constraints.Constraint):
    """Rows of a chain's transition matrix (event_dim 2): entries in [0, 1], every row
    summing to one, except with an end state the last row, which sums to at most one (its
    remainder ``1 - a_NN`` is the exit). Tolerance 1e-6 on the sums, as
    ``constraints.simplex``."""

    event_dim = 2

    def __init__(self, last_row_exits: bool):
        self.last_row_exits = bool(last_row_exits)
        super().__init__()

    def check(self, value):
        entries = ((value >= 0) & (value <= 1)).all(-1)  # (..., N)
        total = value.sum(-1)
        rows = (total - 1).abs() <= 1e-6
        if self.last_row_exits:
            rows = torch.cat([rows[..., :-1], total[..., -1:] <= 1 + 1e-6], -1)
        return (entries & rows).all(-1)

    def __repr__(self):
        last = (", the last row at most one (the rest is the exit)" if self.last_row_exits
                else "")
        return f"TransitionRows(entries in [0, 1], rows summing to one{last})"


_WEIGHTS = constraints.independent(constraints.simplex, 1)
_MEANS = constraints.independent(constraints.real, 3)
_COVS = constraints.independent(constraints.positive_definite, 2)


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

    support = constraints.independent(constraints.real, 2)
    has_rsample = False

    @property
    def arg_constraints(self) -> dict:
        """Constraints of the parameters, checked at construction when validation is on
        (``validate_args=True``, or Pyro's / torch's default): ``trans`` stochastic rows
        (the last one sub-stochastic with an end state), ``weights`` simplex rows,
        ``means`` real, ``covs`` positive definite."""
        return {"trans": _TransitionRows(self.end_state), "weights": _WEIGHTS,
                "means": _MEANS, "covs": _COVS}

    # The parameters by name, for the constraint checks (``self.params`` holds them).
    trans = property(lambda self: self.params.trans, doc="``batch_shape + (N, N)``")
    weights = property(lambda self: self.params.weights, doc="``batch_shape + (N, K)``")
    means = property(lambda self: self.params.means, doc="``batch_shape + (N, K, D)``")
    covs = property(lambda self: self.params.covs, doc="``batch_shape + (N, K, D, D)``")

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
        new = TimeBasedHMMDistribution(p, self.end_state, self.duration, self.lengths,
                                       validate_args=False)
        new._validate_args = self._validate_args  # checked already: pass the setting on
        return new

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
        # Always (validation on or off): a NaN or an infinity would otherwise come back as a
        # NaN log_prob, or as an error naming an internal site. Steps past ``lengths`` are
        # padding and may hold anything.
        bad = ~torch.isfinite(x).all(-1) & (torch.arange(T, device=x.device) < lengths[:, None])
        if bool(bad.any()):
            b, t = (int(i) for i in bad.nonzero()[0])
            raise ValueError(f"value has NaN or infinite entries at {int(bad.sum())} time "
                             f"step(s) (first: sequence {b} of the flattened batch, step {t}); "
                             "the tHMM's likelihood is undefined there")
        log_init, log_trans, log_factors, offset, _ = hmm_factors(
            p, x, lengths, self.end_state if end_state is None else end_state,
            terminal=terminal)
        return batch, p, log_init, log_trans, log_factors, offset, lengths

    # Distribution API ----------------------------------------------------------------------
    def _validate_sample(self, value):
        """Shape checks of ``value`` (``(..., T, D)``, T = ``duration`` when given, leading
        dimensions broadcasting with ``batch_shape``), each a ``ValueError`` naming
        ``value``. NaN and infinite entries (before ``lengths``) are refused by every
        :meth:`log_prob` and :meth:`filter`, validation on or off."""
        if not isinstance(value, torch.Tensor):
            raise ValueError(f"value must be a torch.Tensor, got {type(value).__name__}")
        D = self.params.means.shape[-1]
        if value.dim() < 2 or value.shape[-1] != D:
            raise ValueError(f"expected value of shape (..., T, {D}) (event_shape "
                             f"{tuple(self.event_shape)}), got {tuple(value.shape)}")
        if self.duration is not None and value.shape[-2] != self.duration:
            raise ValueError(f"expected value with T={self.duration} samples (event_shape "
                             f"{tuple(self.event_shape)}), got {value.shape[-2]}")
        try:
            torch.broadcast_shapes(value.shape[:-2], self.batch_shape)
        except RuntimeError:
            raise ValueError(f"value's batch dimensions {tuple(value.shape[:-2])} do not "
                             f"broadcast with batch_shape {tuple(self.batch_shape)}") from None

    def log_prob(self, value):
        """``log p(o_{1:T})``, shape ``broadcast(value.shape[:-2], batch_shape)``."""
        if self._validate_args:
            self._validate_sample(value)
        batch, _, log_init, log_trans, log_factors, offset, lengths = self._flat(value)
        return (log_partition(log_init, log_trans, log_factors, lengths) + offset).reshape(batch)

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
        batch, p, _, _, log_factors, _, _ = self._flat(value, terminal=False,
                                                       any_length=True, end_state=False)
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
        new = TimeBasedHMMDistribution(self.params.to(device), self.end_state, self.duration,
                                       lengths, validate_args=False)
        new._validate_args = self._validate_args
        return new

    def _need_duration(self, what: str) -> int:
        if self.duration is None:
            raise ValueError(f"{what} needs a distribution built with duration=T")
        return self.duration

    def state_marginals(self) -> torch.Tensor:
        """``P(s_t = i)`` of the paths :meth:`sample` draws, ``batch_shape + (T, N)``
        (requires ``duration``; :func:`.paths.state_marginals`)."""
        return state_marginals(self.params.trans, self.end_state,
                               self._need_duration("state_marginals"))

    @property
    def mean(self) -> torch.Tensor:
        """``E[o_t]`` for t = 1..T, ``batch_shape + (T, D)`` (requires ``duration``): the
        exact expectation of :meth:`sample`, the time channel included.

        The GMR with no input (:func:`.paths.path_moments`) under the sampled paths'
        :meth:`state_marginals`, not :meth:`TimeBasedHMM.generate
        <phmm_pyro.models.TimeBasedHMM.generate>`'s GMR path, which conditions the features
        on the time channel (a regression curve ``E[features | tau]``, not a moment of the
        distribution)."""
        return path_moments(self.params, self.state_marginals())[0]

    @property
    def variance(self) -> torch.Tensor:
        """``Var[o_t]`` per dimension, ``batch_shape + (T, D)`` (the diagonal of the
        per-step covariance of :attr:`mean`'s mixture; requires ``duration``)."""
        cov = path_moments(self.params, self.state_marginals())[1]
        return torch.diagonal(cov, dim1=-2, dim2=-1)

    @torch.no_grad()
    def sample_states(self, sample_shape=()):
        """State paths, ``sample_shape + batch_shape + (T,)`` (requires ``duration``).

        With ``end_state`` the path is conditioned on leaving the last state right after
        sample T (it ends in state N); without, the last state is absorbing.
        """
        T, N = self._need_duration("sample_states"), self.n_states
        shape = torch.Size(sample_shape) + self.batch_shape
        log_a, betas = backward_messages(self.params.trans, self.end_state, T)
        s = torch.zeros(shape, dtype=torch.long, device=log_a.device)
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
        if getattr(self, "_chol", None) is None:
            self._chol = torch.linalg.cholesky(self.params.covs)
        return emissions_for_paths(self.params, self._chol, len(self.batch_shape), states)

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
