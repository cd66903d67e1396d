"""Each computation has one home in ``phmm_pyro.ops`` (docs/design.md, "One core").

An AST check over every module of the package: outside its home, no module may define
(by name) or re-derive (by its characteristic code) a Gaussian log-density, GMR, a forward
recursion, stay probabilities -> transition matrix or expected durations, a path length, or
a log-sum-exp. Callers call the home. The patterns are deliberately simple; each has a test
below that it catches the code it is meant to catch (the copies this project once had).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "phmm_pyro"

#: computation -> (its home, the public functions that implement it there)
HOMES = {
    "gaussian_log_density": ("ops/gaussian.py", ("mvn_log_prob", "gaussian_weights")),
    "gmr": ("ops/gaussian.py", ("gaussian_condition", "gmr")),
    "forward_recursion": ("ops/hmm.py", ("forward_backward", "filter_start", "filter_step",
                                         "viterbi", "posteriors_discrete_hmm")),
    "stay_to_transition": ("ops/chain.py", ("stay_to_transition", "expected_state_durations",
                                            "expected_steps", "remaining_steps")),
    "path_length": ("ops/kinematics.py", ("path_length", "arc_length", "segment_lengths")),
    "logsumexp": ("ops/backend.py", ("logsumexp", "logaddexp")),
}

#: modules that share a computation's home: the exact log-space recursions the scaled one
#: of ops/hmm.py falls back on, and the differentiable log-partition of ``log_prob``
COMPANIONS = {
    "forward_recursion": {"ops/hmm_log.py": ("log_space_posteriors", "log_space_log_partition",
                                             "_log_forward"),
                          "ops/partition.py": ("log_partition", "_pairwise_scan")},
}

#: names that, defined anywhere but the home, re-implement the computation
FORBIDDEN_NAMES = {
    "gaussian_log_density": ("mvn_log_prob", "_log_gauss", "log_gauss", "gaussian_log_prob",
                             "gaussian_weights"),
    "gmr": ("gmr", "gaussian_condition", "GMRConditioner"),
    "forward_recursion": ("forward_backward", "filter_step", "filter_start",
                          "_recursion_numpy", "_recursion_torch", "_scaled_recursion",
                          "log_space_posteriors", "log_space_log_partition", "_log_forward",
                          "log_partition", "_pairwise_scan", "_exact_scan"),
    "stay_to_transition": ("stay_to_transition", "expected_state_durations",
                           "_remaining_samples", "remaining_steps"),
    "path_length": ("path_length", "_arc_length", "arc_length", "_mean_path_length"),
    "logsumexp": ("logsumexp", "_logsumexp", "_logsumexp_finite", "logaddexp", "_logaddexp"),
}


def _names(node):
    """Every Name id and Attribute attr under ``node``."""
    out = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Name):
            out.add(n.id)
        elif isinstance(n, ast.Attribute):
            out.add(n.attr)
    return out


def _calls(node):
    """Names of every function called under ``node`` (``np.linalg.norm`` -> ``norm``)."""
    out = []
    for n in ast.walk(node):
        if isinstance(n, ast.Call):
            f = n.func
            out.append(f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", ""))
    return out


def _is_one(node):
    return isinstance(node, ast.Constant) and node.value in (1, 1.0)


def _gaussian_log_density(fn):
    """A log normaliser ``log(2 pi)`` (the Gaussian's constant), or a (triangular /
    Cholesky) solve of a difference with a log-determinant from the factor's diagonal, in
    one function (a Wishart-type prior, solving no difference, is not one)."""
    for n in ast.walk(fn):
        if isinstance(n, ast.Call) and "log" in _calls(n)[:1] and "pi" in _names(n):
            return "log(2 pi)"
    calls = set(_calls(fn))
    if not ("diagonal" in calls and "log" in calls):
        return None
    for n in ast.walk(fn):  # a solve of a difference (x - mu) and a log-determinant
        if isinstance(n, ast.Call) and _calls(n)[:1] and _calls(n)[0] in (
                "solve_triangular", "cholesky_solve", "solve") and any(
                isinstance(e, ast.BinOp) and isinstance(e.op, ast.Sub)
                for a in n.args for e in ast.walk(a)):
            return "solve of (x - mu) + log-determinant"
    return None


def _forward_recursion(fn):
    """A loop over time that propagates a forward variable: inside a ``for`` loop, an
    assignment to ``alpha`` / ``la`` / ``log_alpha`` (or a slice of one) from a matrix
    product or a log-sum-exp / log-add-exp over the previous step."""
    for loop in ast.walk(fn):
        if not isinstance(loop, ast.For):
            continue
        for st in ast.walk(loop):
            if not isinstance(st, (ast.Assign, ast.AugAssign)):
                continue
            targets = st.targets if isinstance(st, ast.Assign) else [st.target]
            tnames = set().union(*(_names(t) for t in targets))
            if not tnames & {"alpha", "la", "log_alpha", "_alpha"}:
                continue
            value = st.value
            # Through the transitions: a name for them in the propagated value.
            if not any(k in x for x in _names(value)
                       for k in ("trans", "stay", "move", "log_a", "A0")) and \
                    not _names(value) & {"A", "a_ij"}:
                continue
            has_matmul = any(isinstance(n, ast.BinOp) and isinstance(n.op, ast.MatMult)
                             for n in ast.walk(value))
            if has_matmul or set(_calls(value)) & {"logsumexp", "logaddexp", "_logaddexp",
                                                   "einsum", "matmul", "bmm"}:
                return "forward variable propagated in a loop"
    return None


def _one_over_one_minus(node):
    """``1 / (1 - a)``: the expected duration of a geometric stay."""
    return (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) and _is_one(node.left)
            and isinstance(node.right, ast.BinOp) and isinstance(node.right.op, ast.Sub)
            and _is_one(node.right.left))


def _superdiagonal(target):
    """``X[..., i[:-1], i[:-1] + 1]``: an index plus one beside the same index."""
    if not isinstance(target, ast.Subscript) or not isinstance(target.slice, ast.Tuple):
        return False
    elts = target.slice.elts
    for a, b in zip(elts, elts[1:], strict=False):
        if isinstance(b, ast.BinOp) and isinstance(b.op, ast.Add) and _is_one(b.right) and \
                ast.dump(b.left) == ast.dump(a):
            return True
    return False


def _stay_to_transition(fn):
    """``1 / (1 - a)`` anywhere, or a subscript assignment of ``1 - stay`` (the advance
    probability written next to the stay on the diagonal)."""
    for n in ast.walk(fn):
        if _one_over_one_minus(n):
            return "1 / (1 - a)"
        if isinstance(n, ast.Assign) and any(_superdiagonal(t) for t in n.targets):
            return "A[i, i+1] = ... (a banded matrix written by hand)"
        if isinstance(n, ast.Call) and getattr(n.func, "attr", None) == "diag_embed" and \
                any(k.arg == "offset" for k in n.keywords):
            return "diag_embed(..., offset=1) (a banded matrix written by hand)"
        if isinstance(n, ast.Assign) and any(isinstance(t, ast.Subscript) for t in n.targets):
            v = n.value
            if isinstance(v, ast.BinOp) and isinstance(v.op, ast.Sub) and _is_one(v.left) and \
                    any("stay" in x for x in _names(v.right)):
                return "A[i, i+1] = 1 - stay"
    return None


def _path_length(fn):
    """``norm(diff(positions))``: segment lengths of a polyline."""
    for n in ast.walk(fn):
        if isinstance(n, ast.Call) and _calls(n)[:1] == ["norm"] and n.args and \
                isinstance(n.args[0], ast.Call) and _calls(n.args[0])[:1] == ["diff"]:
            return "norm(diff(...))"
    return None


def _logsumexp(fn):
    """``m + log(sum(exp(a - m)))`` written out."""
    for n in ast.walk(fn):
        if isinstance(n, ast.Call) and _calls(n)[:1] == ["log"] and n.args:
            inner = _calls(n.args[0])
            if inner[:1] == ["sum"] and any(c in ("exp", "exp_floor", "_exp_floor")
                                            for c in inner[1:]):
                for e in ast.walk(n.args[0]):
                    if isinstance(e, ast.BinOp) and isinstance(e.op, ast.Sub):
                        return "log(sum(exp(a - m)))"
    return None


PATTERNS = {
    "gaussian_log_density": _gaussian_log_density,
    "forward_recursion": _forward_recursion,
    "stay_to_transition": _stay_to_transition,
    "path_length": _path_length,
    "logsumexp": _logsumexp,
}


def violations(source: str, module: str):
    """``(computation, where, why)`` for every copy of a computation in ``source`` that is
    not in its home ``module`` (relative to the package, e.g. ``ops/hmm.py``)."""
    tree = ast.parse(source)
    found = []
    defs = [n for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))]
    for what, (home, _) in HOMES.items():
        if module == home or module in COMPANIONS.get(what, {}):
            continue
        for d in defs:
            if d.name in FORBIDDEN_NAMES[what]:
                found.append((what, f"{module}:{d.lineno} {d.name}", "defines the name"))
        check = PATTERNS.get(what)
        if check is None:
            continue
        for d in defs:
            if isinstance(d, ast.ClassDef):
                continue
            why = check(d)
            if why:
                found.append((what, f"{module}:{d.lineno} {d.name}", why))
    # Expressions outside any function (module level, class bodies) too.
    if module != HOMES["stay_to_transition"][0]:
        for n in ast.walk(tree):
            if _one_over_one_minus(n) and not any(
                    d.lineno <= n.lineno <= (d.end_lineno or d.lineno) for d in defs
                    if not isinstance(d, ast.ClassDef)):
                found.append(("stay_to_transition", f"{module}:{n.lineno}", "1 / (1 - a)"))
    # A finding inside a nested def is reported once per enclosing def: deduplicate.
    return sorted(set(found))


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def test_every_home_exists_and_defines_its_functions():
    for what, (home, names) in HOMES.items():
        tree = ast.parse((PACKAGE / home).read_text())
        defined = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
        missing = set(names) - defined
        assert not missing, f"{what}: {home} lacks {sorted(missing)}"
    for what, modules in COMPANIONS.items():
        for module, names in modules.items():
            tree = ast.parse((PACKAGE / module).read_text())
            missing = set(names) - {n.name for n in ast.walk(tree)
                                    if isinstance(n, ast.FunctionDef)}
            assert not missing, f"{what}: {module} lacks {sorted(missing)}"


def test_no_computation_outside_its_home():
    found = []
    for path in _modules():
        module = path.relative_to(PACKAGE).as_posix()
        found += violations(path.read_text(), module)
    assert not found, "computations outside their home in ops/ (call the home instead):\n" + \
        "\n".join(f"  {w}: {where} ({why})" for w, where, why in found)


# The patterns catch what they are meant to -------------------------------------------------

COPIES = {
    "gaussian_log_density": '''
def density(z, mu, cov):
    L = np.linalg.cholesky(cov)
    maha = (np.linalg.solve(L, (z - mu).T) ** 2).sum(0)
    return -0.5 * (maha + 2 * np.log(np.diagonal(L)).sum() + len(mu) * np.log(2 * np.pi))
''',
    "forward_recursion": '''
def filt(la, log_trans, factors):
    for t in range(1, len(factors)):
        la = torch.logsumexp(la[:, :, None] + log_trans, -2) + factors[t]
    return la
''',
    "stay_to_transition": '''
def build(stay, N):
    trans = np.zeros((N, N))
    trans[idx, idx] = stay
    trans[idx[:-1], idx[:-1] + 1] = 1.0 - stay[:-1]
    return trans
''',
    "stay_to_transition#diag_embed": '''
def build(stay):
    return torch.diag_embed(stay) + torch.diag_embed(1.0 - stay[:, :-1], offset=1)
''',
    "path_length": '''
def length(xy):
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
''',
    "logsumexp": '''
def lse(a):
    m = a.max(-1, keepdims=True)
    return m + np.log(np.sum(np.exp(a - m), -1, keepdims=True))
''',
}


@pytest.mark.parametrize("what", sorted(COPIES))
def test_patterns_catch_a_copy(what):
    found = violations(COPIES[what], "somewhere.py")
    assert [f for f in found if f[0] == what.split("#")[0]], found


def test_patterns_catch_durations_and_gmr_by_name():
    src = '''
class GMRConditioner:
    pass

def expected(stay):
    return (1.0 / (1.0 - stay)).sum()
'''
    kinds = {f[0] for f in violations(src, "somewhere.py")}
    assert {"gmr", "stay_to_transition"} <= kinds


def test_calling_the_home_is_fine():
    src = '''
from phmm_pyro.ops import gmr, mvn_log_prob, path_length, filter_step, logsumexp

def caller(w, mu, cov, x, la, s, m, f, xy):
    r = gmr(w, mu, cov, [0], [1], x)
    for t in range(3):
        la = filter_step(la, s, m, f[t])
    return r, mvn_log_prob(x, mu, cov), path_length(xy), logsumexp(la, -1)
'''
    assert violations(src, "somewhere.py") == []
