"""Issue 20, property-based: edited model files with recomputed digests.

Every generated edit - a metadata value replaced by another JSON value (numbers including
NaN and infinities, text, lists, mappings with ``_target_`` or function names, None), an
unknown key added, an environment range or demonstration statistic changed, a tensor's
dtype, shape or values changed - gives one of two outcomes, never a third:

- a one-line :class:`~phmm_pyro.errors.ModelFileError` (the library's own type), or
- a system that loads, passes the semantic checks again, and answers a query with a
  finite motion or the library's own one-line refusal.

Never another exception, never an import or a call of anything the file names, never a
half-written file. The case counts are in ``CASES`` (the default run) and ``-m slow``;
queries (sentence, environment, strict) get the same either-or (``QUERY_CASES``).
"""

import hashlib
import importlib
import json
import math
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from phmm_pyro import MotionLanguageSystem
from phmm_pyro.data import make_navigation_dataset
from phmm_pyro.errors import ModelFileError, PhmmError

CASES = 150
SLOW_CASES = 1500
NAV = {"_target_": "phmm_pyro.scenarios.NavigationScenario", "seed": 0, "n_per_primitive": 4}


@pytest.fixture(scope="module")
def original():
    """(header, tensors, meta) of a small model file, read once."""
    from safetensors import safe_open

    from phmm_pyro.models import ConvergenceWarning

    data = make_navigation_dataset(seed=1, n_per_primitive=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        system = MotionLanguageSystem.fit(data, n_states=3, thmm_kwargs={"max_iter": 5},
                                          config={"data": NAV})
    with tempfile.TemporaryDirectory() as d:
        path = system.save(Path(d) / "m.safetensors")
        with safe_open(str(path), framework="numpy") as fh:
            header = dict(fh.metadata())
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    return header, tensors, json.loads(header["meta"])


def _digest(a):
    a = np.ascontiguousarray(a)
    return hashlib.sha256(f"{a.dtype.str}{a.shape}".encode() + a.tobytes()).hexdigest()


def write(path, header, tensors, meta):
    from safetensors.numpy import save

    text = json.dumps(meta)
    header = {**header, "meta": text, "meta_sha256": hashlib.sha256(text.encode()).hexdigest(),
              "sha256": json.dumps({k: _digest(v) for k, v in tensors.items()})}
    path.write_bytes(save({k: np.ascontiguousarray(v) for k, v in tensors.items()},
                          metadata=header))


def paths(node, prefix=()):
    """Every path into a JSON document (keys and list indices), the root excluded."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node[:6]):  # the first few items of long lists
            yield (*prefix, i)
            yield from paths(v, (*prefix, i))


def set_at(doc, path, value):
    node = doc
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-10**12, 10**12),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0, -1, 1e308, 1e-300]),
    st.text(max_size=12),
    st.sampled_from(["os.system", "builtins.exec", "phmm_pyro.cli.train.train",
                     "phmm_pyro.scenarios.navigation_figures._csv", "__import__"]))
JSON = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=3),
    st.dictionaries(st.sampled_from(["_target_", "kind", "name", "function", "x"]), inner,
                    max_size=3)), max_leaves=6)
RANGES = st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=3)
DTYPES = st.sampled_from([np.int64, np.int32, np.float16, np.float32, np.float64, np.uint8])


@st.composite
def edits(draw, meta_paths, tensor_names):
    kind = draw(st.sampled_from(["meta value", "unknown key", "env range", "demo stats",
                                 "tensor dtype", "tensor values", "tensor shape"]))
    if kind == "meta value":
        return kind, draw(st.sampled_from(meta_paths)), draw(JSON)
    if kind == "unknown key":
        return kind, draw(st.sampled_from(["evil", "_target_", "hook"])), draw(JSON)
    if kind == "env range":
        return kind, "box_size", draw(RANGES)
    if kind == "demo stats":
        return kind, draw(st.sampled_from(["duration", "path_length", "peak_speed"])), \
            draw(st.one_of(RANGES, st.floats(allow_nan=True, allow_infinity=True)))
    name = draw(st.sampled_from(tensor_names))
    if kind == "tensor dtype":
        return kind, name, draw(DTYPES)
    if kind == "tensor values":
        return kind, name, draw(st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -1.0, 1e300,
                                                 1e-300]))
    return kind, name, draw(st.sampled_from(["drop last", "flatten", "add axis"]))


def apply(edit, tensors, meta):
    kind, where, value = edit
    if kind == "meta value":
        set_at(meta, where, value)
    elif kind == "unknown key":
        meta[where] = value
    elif kind == "env range":
        meta["env_ranges"]["box_size"] = value
    elif kind == "demo stats":
        meta["demo_stats"][next(iter(meta["demo_stats"]))][where] = value
    elif kind == "tensor dtype":
        tensors[where] = tensors[where].astype(value)
    elif kind == "tensor values":
        a = np.array(tensors[where], dtype=np.float64, copy=True).reshape(-1)
        if a.size:
            a[0] = value
        tensors[where] = a.reshape(tensors[where].shape).astype(tensors[where].dtype)
    else:
        a = tensors[where]
        tensors[where] = {"drop last": a[:-1] if a.ndim else a, "flatten": a.reshape(-1),
                          "add axis": a[None]}[value]


def check_case(original, edit, tmp):
    header, tensors, meta = original
    tensors = {k: v.copy() for k, v in tensors.items()}
    meta = json.loads(json.dumps(meta))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a cast of NaN to int, as edited
        apply(edit, tensors, meta)
    path = Path(tmp) / "edited.safetensors"
    write(path, header, tensors, meta)
    try:
        system = MotionLanguageSystem.load(path)
    except ModelFileError as e:
        assert "\n" not in str(e).strip() and str(e).startswith(str(path)), str(e)
        return "refused"
    from phmm_pyro.io.semantics import check_semantics

    check_semantics(system)  # what loaded means what it must
    try:
        res = system.generate("turn left", {"box_size": 2.0})
    except PhmmError as e:
        assert "\n" not in str(e).strip()
        return "query refused"
    xy = res.trajectory[["x", "y"]].to_numpy()
    assert np.isfinite(xy).all() and math.isfinite(res.duration) and res.duration > 0
    return "loaded"


def run_property(original, max_examples):
    header, tensors, meta = original
    meta_paths = [p for p in paths(meta) if p[0] != "versions"]
    names = sorted(tensors)
    seen = {}
    calls = []
    real_import = importlib.import_module

    @settings(max_examples=max_examples, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(edit=edits(meta_paths, names))
    def prop(edit):
        with tempfile.TemporaryDirectory() as tmp:
            outcome = check_case(original, edit, tmp)
            assert sorted(p.name for p in Path(tmp).iterdir()) == ["edited.safetensors"]
        seen[outcome] = seen.get(outcome, 0) + 1

    def spy(name, *a, **k):
        calls.append(name)
        return real_import(name, *a, **k)

    importlib.import_module = spy
    try:
        prop()
    finally:
        importlib.import_module = real_import
    named = {"os", "builtins"}  # already imported; what matters is that nothing was asked for
    assert not [c for c in calls if c.split(".")[0] in named or "navigation_figures" in c
                or c.startswith("phmm_pyro.cli")], calls
    print(f"\nmodel-file edits: {sum(seen.values())} cases: {seen}", file=sys.stderr)
    return seen


def test_edited_model_files_are_refused_in_one_line_or_load_meaningfully(original):
    seen = run_property(original, CASES)
    assert sum(seen.values()) == CASES and seen.get("refused", 0) > 0


@pytest.mark.slow
def test_edited_model_files_many_cases(original):
    seen = run_property(original, SLOW_CASES)
    assert sum(seen.values()) == SLOW_CASES


@pytest.fixture(scope="module")
def loaded(original, tmp_path_factory):
    header, tensors, meta = original
    path = tmp_path_factory.mktemp("prop_model") / "m.safetensors"
    write(path, header, tensors, meta)
    return MotionLanguageSystem.load(path)


WORDS = st.sampled_from(["turn", "left", "right", "go", "straight", "behind", "the", "box",
                         "fast", "slow", "to", "of", "${oc.env:HOME}", "!!!", "", "and"])
PRIMITIVES = st.sampled_from(["turn left", "go straight", "go behind the box right",
                              "go to the left of the box"])
SENTENCES = st.one_of(
    PRIMITIVES, st.tuples(PRIMITIVES, st.lists(WORDS, max_size=3)).map(
        lambda p: " ".join([p[0], *p[1]])),
    st.lists(WORDS, max_size=6).map(" ".join), st.text(max_size=20), st.none(), st.integers())
ENV_VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                       st.sampled_from([-5.0, 0.0, 1e-17, 1e308, 2.0]), st.booleans(),
                       st.text(max_size=3), st.none())
ENVS = st.one_of(st.fixed_dictionaries({"box_size": st.floats(0.5, 6.0)}),
                 st.fixed_dictionaries({"box_size": ENV_VALUES}),
                 st.dictionaries(st.sampled_from(["box_size", "mass", ""]), ENV_VALUES,
                                 max_size=2))
QUERY_CASES = 150
SLOW_QUERY_CASES = 1500


def run_queries(loaded, n):
    seen = {}

    @settings(max_examples=n, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(sentence=SENTENCES, env=ENVS, strict=st.booleans())
    def prop(sentence, env, strict):
        try:
            res = loaded.generate(sentence, env, strict=strict)
        except PhmmError as e:
            assert "\n" not in str(e).strip()
            seen["refused"] = seen.get("refused", 0) + 1
            return
        xy = res.trajectory[["x", "y"]].to_numpy()
        assert np.isfinite(xy).all() and math.isfinite(res.duration) and res.duration > 0
        assert all(isinstance(w, str) and "\n" not in w for w in res.warnings)
        seen["generated"] = seen.get("generated", 0) + 1

    prop()
    print(f"\nqueries: {sum(seen.values())} cases: {seen}", file=sys.stderr)
    assert sum(seen.values()) == n and seen.get("generated", 0) > 0


def test_queries_are_refused_in_one_line_or_give_a_finite_motion(loaded):
    run_queries(loaded, QUERY_CASES)


@pytest.mark.slow
def test_queries_many_cases(loaded):
    run_queries(loaded, SLOW_QUERY_CASES)
