"""What every value of a loaded learner file must be: the checks its constructors and setters make.

:func:`check_loaded` runs on each object :func:`hhmm_gym.persistence.load_state` rebuilt, parts
before their owners: a dataclass's ``__post_init__``, then the check its class names in its
``_saved`` declaration (:class:`hhmm_gym.saving.Saved`; the ``*_state`` functions here). Classes
without a check of their own (frame settings, the segmenter's stages, the library's nodes and
exemplars) are checked by their owner, which knows what they must agree with.

A part checks its own values (types, ranges, finiteness, shapes against each other); an owner
checks that its parts are of the right classes and agree with each other and with the frames they
were made from. The rules reuse the classes' own validation where they have it: the configs'
``__post_init__``; the HMMs' ``_check`` (hhmm_gym.hmm.base) and the constructors of the upper HMM
and the window stream, called again with the loaded settings; ``GaussianHMM._check_fitted_arrays``;
and a segmenter and a learner made afresh from the loaded settings, whose derived sizes and
settings the loaded ones must have.

Above the usual 400 lines on purpose: a learner file holds some twenty classes' state, and what
makes each of them safe to go on from belongs in one place beside the allow-list of
:mod:`hhmm_gym.persistence`. ``tests/test_loader_fuzz.py`` mutates every stored field and checks
that a file either is refused here, naming the field, or loads into a learner that goes on.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter, deque
from typing import Any, NoReturn

import numpy as np

from .errors import FormatError

# Counts and frame indices beyond this come from no real stream (and stay exact as floats).
MAX_INT = 2**53
# Floats the learner computes without a range of their own (log-likelihoods, distances, sums):
# beyond this their squares and sums of a million of them would overflow.
HUGE = 1e100
# A prediction follows a primitive's mean path (models' means are within HUGE): beyond this, its
# squared error would overflow.
PREDICTION_BOUND = 1e150

SEGMENTER = "hhmm_gym.segmentation.segmenter:OnlineSegmenter"
SERIES = "hhmm_gym.segmentation.segmenter:_Series"
SEGMENTER_CONFIG = "hhmm_gym.segmentation.config:SegmenterConfig"
IDLE = "hhmm_gym.segmentation.stages:IdleRuns"
ASSEMBLER = "hhmm_gym.segmentation.stages:Assembler"
WINDOWS = "hhmm_gym.segmentation.windows:WindowDistanceStream"
VITERBI = "hhmm_gym.segmentation.viterbi:SwitchViterbi"
LIBRARY = "hhmm_gym.primitives.library:PrimitiveLibrary"
LIBRARY_CONFIG = "hhmm_gym.primitives.config:LibraryConfig"
NODE = "hhmm_gym.primitives.tree:Node"
EXEMPLAR = "hhmm_gym.primitives.tree:Exemplar"
GAUSSIAN = "hhmm_gym.hmm.gaussian:GaussianHMM"
GMM = "hhmm_gym.hmm.mixture:GMMHMM"
FACTORIAL = "hhmm_gym.hmm.factorial:FactorialHMM"
UPPER = "hhmm_gym.upper.model:UpperHMM"
SEQUENCES = "hhmm_gym.upper.sequences:PartialSequences"
ONLINE = "hhmm_gym.primitives.online:OnlineRecognizer"
LEARNER = "hhmm_gym.learner:IncrementalHHMMLearner"
LEARNER_CONFIG = "hhmm_gym.learner:LearnerConfig"
MODELS = {"hmm": GAUSSIAN, "gmm-hmm": GMM, "fhmm": FACTORIAL}


def class_name(obj: Any) -> str:
    """``module:qualname`` of an object's class, as files name classes."""
    return f"{type(obj).__module__}:{type(obj).__qualname__}"


def _show(v: Any) -> str:
    if isinstance(v, np.ndarray):
        return f"an array of shape {v.shape} and dtype {v.dtype}"
    text = repr(v)
    return text if len(text) <= 60 else f"a {type(v).__name__} ({text[:40]}...)"


# ------------------------------------------------------------------ values, each named by `what`
def fail(what: str, problem: str) -> NoReturn:
    raise FormatError(f"{what} {problem}")


def integer(v: Any, what: str, lo: int = 0, hi: int = MAX_INT, none: bool = False) -> int | None:
    """``v`` if it is an int (not a bool) in ``[lo, hi]``, or None where ``none``."""
    if v is None and none:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        fail(what, f"must be an integer in [{lo}, {hi}]{' or None' if none else ''}, got {_show(v)}")
    return v


def number(
    v: Any, what: str, lo: float = -HUGE, hi: float = HUGE, none: bool = False, positive: bool = False
) -> float | None:
    """``v`` if it is an int or float in ``[lo, hi]`` (and > 0 where ``positive``), or None.

    Never NaN; infinite only where the bounds are (``lo=-np.inf, hi=np.inf``).
    """
    if v is None and none:
        return None
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and lo <= v <= hi  # (never NaN)
    if not ok or (positive and not v > 0):
        want = ("> 0" if positive else f"in [{lo:g}, {hi:g}]") + (" or None" if none else "")
        fail(what, f"must be a {'finite ' if math.isfinite(hi - lo) else ''}number {want}, got {_show(v)}")
    return v


def flag(v: Any, what: str) -> bool:
    if not isinstance(v, bool):
        fail(what, f"must be True or False, got {_show(v)}")
    return v


def text(v: Any, what: str, none: bool = False, choices: tuple | None = None) -> str | None:
    if v is None and none:
        return None
    if not isinstance(v, str) or (choices is not None and v not in choices):
        want = f"one of {list(choices)}" if choices else "a string"
        fail(what, f"must be {want}{' or None' if none else ''}, got {_show(v)}")
    return v


def array(
    v: Any,
    what: str,
    shape: tuple,
    dtype: type = np.float64,
    lo: float = -HUGE,
    hi: float = HUGE,
    inf: bool = False,
) -> np.ndarray:
    """``v`` if it is an array of ``dtype`` and ``shape`` (None: any length), its values in ``[lo, hi]``.

    Float values must be finite (``inf``: +inf is allowed too); integers within the bounds.
    """
    if (
        not isinstance(v, np.ndarray)
        or v.dtype != dtype
        or v.ndim != len(shape)
        or any(n is not None and n != m for n, m in zip(shape, v.shape, strict=True))
    ):
        want = str(tuple("n" if n is None else n for n in shape)).replace("'", "")
        fail(what, f"must have shape {want} and dtype {np.dtype(dtype)}, got {_show(v)}")
    if v.size and v.dtype.kind in "fi":
        if v.dtype.kind == "f" and np.isnan(v).any():
            fail(what, "holds NaN")
        low, high = (v.min(), v[v < np.inf].max(initial=lo)) if inf else (v.min(), v.max())
        if low < lo or high > hi:
            x = low if low < lo else high
            fail(what, f"holds {x.item()!r}, outside [{lo:g}, {hi:g}]{' (or +inf)' if inf else ''}")
    return v


def stochastic(v: Any, what: str, shape: tuple, positive: bool = False) -> np.ndarray:
    """A probability array of ``shape`` whose last axis sums to 1 (every entry > 0 where ``positive``)."""
    a = array(v, what, shape, lo=0.0, hi=1.0 + 1e-9)
    if a.size and not np.allclose(a.sum(axis=-1), 1.0):
        fail(what, "must have rows that sum to 1")
    if positive and a.size and not (a > 0).all():
        fail(what, "must be > 0 everywhere (every probability is floored above 0)")
    return a


def items(v: Any, what: str, kinds: tuple = (list,)) -> list:
    """``v``'s items if it is one of ``kinds`` (list, deque, tuple)."""
    if not isinstance(v, kinds) or isinstance(v, str):
        fail(what, f"must be a {' or '.join(k.__name__ for k in kinds)}, got {_show(v)}")
    return list(v)


def instance(v: Any, what: str, name: str, none: bool = False) -> Any:
    """``v`` if it is an object of class ``name`` (module:qualname), or None where ``none``."""
    if v is None and none:
        return None
    if class_name(v) != name:
        fail(what, f"must be a {name.split(':')[1]}{' or None' if none else ''}, got {_show(v)}")
    return v


def same(a: Any, b: Any) -> bool:
    """Equal, and of the same types field by field (2.0 is not the frame count 2)."""
    if dataclasses.is_dataclass(a) and type(a) is type(b):
        return all(same(getattr(a, x.name), getattr(b, x.name)) for x in dataclasses.fields(a))
    return type(a) is type(b) and a == b


class _Fields:
    """A loaded object's attributes, read for its checks: each error names the class and attribute.

    :meth:`done` refuses an attribute that no check read (every stored field is checked).
    """

    def __init__(self, name: str, obj: Any) -> None:
        self.cls = name.split(":")[1]
        self.vars = vars(obj)
        self.seen: set[str] = set()

    def __call__(self, attr: str) -> Any:
        if attr not in self.vars:
            raise FormatError(f"{self.cls} has no {attr}")
        self.seen.add(attr)
        return self.vars[attr]

    def at(self, attr: str) -> str:
        return f"{self.cls}.{attr}"

    def fail(self, attr: str, problem: str) -> NoReturn:
        fail(self.at(attr), problem)

    def int(self, attr: str, lo: int = 0, hi: int = MAX_INT, none: bool = False) -> int | None:
        return integer(self(attr), self.at(attr), lo, hi, none)

    def num(self, attr: str, lo: float = -HUGE, hi: float = HUGE, none: bool = False, positive: bool = False):
        return number(self(attr), self.at(attr), lo, hi, none, positive)

    def flag(self, attr: str) -> bool:
        return flag(self(attr), self.at(attr))

    def text(self, attr: str, none: bool = False, choices: tuple | None = None) -> str | None:
        return text(self(attr), self.at(attr), none, choices)

    def array(self, attr: str, shape: tuple, dtype: type = np.float64, **kw) -> np.ndarray:
        return array(self(attr), self.at(attr), shape, dtype, **kw)

    def obj(self, attr: str, name: str, none: bool = False) -> Any:
        return instance(self(attr), self.at(attr), name, none)

    def equal(self, attr: str, want: Any, why: str = "what its settings give") -> Any:
        """The attribute, which must be ``want`` (of its type: 3 is not 3.0 is not True)."""
        v = self(attr)
        if not same(v, want):
            self.fail(attr, f"must be {_show(want)} ({why}), got {_show(v)}")
        return v

    def done(self) -> None:
        left = set(self.vars) - self.seen
        if left:
            raise FormatError(f"{self.cls} attribute(s) {sorted(left)} are not checked on load")


def _settings(what: str, make) -> Any:
    """``make()`` (a constructor called with loaded settings); its refusal is the file's fault."""
    try:
        return make()
    except (TypeError, ValueError, OverflowError, MemoryError) as exc:
        fail(what, f"are not valid: {exc}")


# ------------------------------------------------------------------------------- the models
def _fitting(f: _Fields, **settings) -> dict:
    """An HMM's settings: its variance floor, iterations and tolerance, and ``settings``."""
    return {
        "min_covar": f.num("min_covar", positive=True),
        "n_iter": f.int("n_iter"),
        "tol": f.num("tol"),
        **settings,
    }


def _covariances(f: _Fields, shape: tuple, full: bool, floor: float) -> np.ndarray:
    """``covars_``: variances at or above the floor, or (full) matrices whose eigenvalues are.

    A full covariance's off-diagonal entries may be negative; ``fit`` floors its eigenvalues.
    """
    if not full:
        return f.array("covars_", shape, lo=floor * (1 - 1e-9))
    cov = f.array("covars_", shape)
    if not np.allclose(cov, np.swapaxes(cov, -1, -2), rtol=1e-9, atol=0):
        f.fail("covars_", "must hold symmetric matrices")
    if not (np.linalg.eigvalsh(cov) >= floor * (1 - 1e-6)).all():
        f.fail("covars_", f"must be positive definite with eigenvalues at or above min_covar ({floor:g})")
    return cov


def _history(f: _Fields) -> None:
    """An HMM's record of its last fit: ``history_``, ``converged_``, ``n_iter_``."""
    for i, v in enumerate(items(f("history_"), f.at("history_"))):
        number(v, f"{f.at('history_')}[{i}]")
    f.flag("converged_")
    f.int("n_iter_")


def gaussian_state(f: _Fields, m: Any) -> None:
    from .hmm import GaussianHMM

    kw = _fitting(
        f,
        n_states=f.int("n_states", 1),
        topology=f.text("topology", choices=("left-right", "ergodic")),
        max_jump=f.int("max_jump", 1),
        covariance_type=f.text("covariance_type", choices=("diag", "full")),
        params=f.text("params"),
        init_params=f.text("init_params"),
        random_state=f.int("random_state", none=True),
    )
    _settings(f"{f.cls} settings", lambda: GaussianHMM(**kw)._check())
    _history(f)
    learned = ("startprob_", "transmat_", "means_", "covars_")
    # an unfitted model: no learned arrays (files written before the HMMs' shared constructor) or
    # all of them None (files written since)
    present = [a for a in learned if a in f.vars and f(a) is not None]
    if not present:
        return
    missing = next((a for a in learned if a not in present), None)
    if missing is not None:
        if missing not in f.vars:
            f(missing)  # "has no means_"
        f.fail(missing, "is None while the model's other learned arrays are set")
    N = kw["n_states"]
    K = f.array("means_", (N, None)).shape[1]
    full = kw["covariance_type"] == "full"
    _covariances(f, (N, K, K) if full else (N, K), full, kw["min_covar"])
    stochastic(f("startprob_"), f.at("startprob_"), (N,))
    A = stochastic(f("transmat_"), f.at("transmat_"), (N, N))
    try:
        m._check_fitted_arrays()  # the model's own check of its learned arrays
    except (AttributeError, ValueError) as exc:
        fail(f.cls, f"learned arrays are not valid: {exc}")
    if (A[~m.transition_mask] != 0).any():
        f.fail("transmat_", f"allows transitions its {kw['topology']} topology forbids")


def mixture_state(f: _Fields, m: Any) -> None:
    from .hmm import GMMHMM

    kw = _fitting(
        f,
        n_states=f.int("n_states", 1),
        n_mix=f.int("n_mix", 1),
        covariance_type=f.text("covariance_type", choices=("diag", "full")),
        topology=f.text("topology", choices=("left-right", "ergodic")),
        random_state=f.int("random_state", -MAX_INT, none=True),
    )
    _settings(f"{f.cls} settings", lambda: GMMHMM(**kw)._check())
    _history(f)
    if all(f(a) is None for a in ("startprob_", "transmat_", "weights_", "means_", "covars_")):
        return
    N, M = kw["n_states"], kw["n_mix"]
    K = f.array("means_", (N, M, None)).shape[2]
    stochastic(f("startprob_"), f.at("startprob_"), (N,))
    stochastic(f("transmat_"), f.at("transmat_"), (N, N))
    stochastic(f("weights_"), f.at("weights_"), (N, M))
    full = kw["covariance_type"] == "full"
    _covariances(f, (N, M, K, K) if full else (N, M, K), full, kw["min_covar"])


def factorial_state(f: _Fields, m: Any) -> None:
    from .hmm import FactorialHMM

    kw = _fitting(  # (bounded before the constructor raises n_states to the n_chains)
        f,
        n_chains=f.int("n_chains", 1, 12),
        n_states=f.int("n_states", 1, 4096),
        random_state=f.int("random_state", -MAX_INT, none=True),
        topology=f.text("topology", choices=("left-right", "ergodic")),
    )
    _settings(f"{f.cls} settings", lambda: FactorialHMM(**kw)._check())
    _history(f)
    if all(f(a) is None for a in ("startprob_", "transmat_", "weights_", "covars_")):
        return
    C, K = kw["n_chains"], kw["n_states"]
    D = f.array("weights_", (C, None, K)).shape[1]
    stochastic(f("startprob_"), f.at("startprob_"), (C, K))
    stochastic(f("transmat_"), f.at("transmat_"), (C, K, K))
    f.array("covars_", (D,), lo=kw["min_covar"] * (1 - 1e-9))


def _features(model: Any) -> int | None:
    return model.n_features_ if hasattr(model, "means_") or hasattr(model, "weights_") else None


# ---------------------------------------------------------------------------- the upper HMM
def upper_state(f: _Fields, up: Any) -> None:
    from .upper import UpperHMM

    kw = {
        "new_state_prob": f.num("new_state_prob"),
        "min_visits": f.num("min_visits", lo=0.0),
        "min_prob": f.num("min_prob"),
        "prune": f.num("prune"),
        "n_iter": f.int("n_iter", 1),
    }
    _settings(f"{f.cls} settings", lambda: UpperHMM(0, **kw))
    N = f.array("startprob_", (None,), lo=0.0, hi=1.0 + 1e-9).shape[0]
    positive = kw["min_prob"] > 0
    stochastic(f("startprob_"), f.at("startprob_"), (N,), positive)
    stochastic(f("transmat_"), f.at("transmat_"), (N, N), positive)
    trained = f.array("trained_", (N,), bool)
    counts = f.array("row_counts_", (N,), np.int64, lo=0, hi=MAX_INT)
    if ((counts > 0) != trained).any():
        f.fail("trained_", "must mark exactly the rows with a sequence count (row_counts_ > 0)")
    f.int("n_sequences_")


def sequences_state(f: _Fields, sq: Any) -> None:
    rows = items(f("_rows"), f.at("_rows"))
    ids = items(f("_ids"), f.at("_ids"))
    if len(ids) != len(rows):
        f.fail("_ids", f"must hold one id per row of _rows ({len(rows)}), got {len(ids)}")
    width = None
    for i, (row, pid) in enumerate(zip(rows, ids, strict=True)):
        r = array(row, f"{f.at('_rows')}[{i}]", (width,), lo=-np.inf)
        width = len(r)
        if not (width and np.isfinite(r.max())):
            f.fail("_rows", f"row {i} gives the segment zero likelihood under every primitive")
        integer(pid, f"{f.at('_ids')}[{i}]", 0, width - 1)
    f.int("finished")
    if "_last_ids" in f.vars:
        for i, pid in enumerate(items(f("_last_ids"), f.at("_last_ids"))):
            integer(pid, f"{f.at('_last_ids')}[{i}]")


def online_state(f: _Fields, r: Any) -> None:
    """An :class:`~hhmm_gym.primitives.online.OnlineRecognizer` on its own (the learner checks it
    against its library and frame count)."""
    f.num("restart", 0.0, 1.0)
    f.num("upper_weight", 0.0, 1.0)
    n = f.int("_n")
    labels = f.array("_labels", (None,), np.int32, lo=-1)
    if len(labels) < n:
        f.fail("_labels", f"must hold the labels of the {n} frames filtered, got {len(labels)}")
    sizes = [
        integer(v, f"{f.at('_n_states')}[{i}]", 1)
        for i, v in enumerate(items(f("_n_states"), f.at("_n_states")))
    ]
    alpha = f.array("_alpha", (len(sizes), max(sizes, default=0)), lo=0.0, hi=1.0 + 1e-9)
    if sizes and not np.isclose(alpha.sum(), 1.0):
        f.fail("_alpha", "must sum to 1 (the filtered probability of every primitive's states)")
    width = None
    for i, x in enumerate(items(f("_recent"), f.at("_recent"))):
        width = len(array(x, f"{f.at('_recent')}[{i}]", (width,)))


# ----------------------------------------------------------------------- the segmenter's parts
def windows_state(f: _Fields, w: Any) -> None:
    from .segmentation.windows import WindowDistanceStream

    D, W, H = f.int("n_dims", 1), f.int("window", 1), f.int("horizon", 1)
    sigma = f.num("sigma", positive=True)
    B = f.equal("size", W + H, "window + horizon")
    f.int("t", -1)
    f.array("_y", (B, D))
    slack = 1e-9 * W * W
    f.array("_k", (B, B), lo=0.0, hi=1.0 + 1e-9)  # kernel values
    f.array("_r", (B,), lo=-slack, hi=W + slack)  # sums of W of them
    f.array("_self", (B,), lo=-slack, hi=W * W + slack)  # sums of W^2 of them
    # (after the buffers: the constructor allocates buffers of that size)
    _settings(f"{f.cls} settings", lambda: WindowDistanceStream(D, W, H, sigma))
    inv = f.num("_inv", positive=True)
    if not math.isclose(inv, 1.0 / (4.0 * sigma**2), rel_tol=1e-9):
        f.fail("_inv", f"must be 1 / (4 sigma^2) for sigma {sigma:g}, got {inv!r}")


def viterbi_state(f: _Fields, v: Any) -> None:
    from .segmentation.viterbi import SwitchViterbi

    C, H = f.num("switch_cost", positive=True), f.int("horizon", 1)
    f.int("max_pending", 1)
    t, root, first = f.int("t", -1), f.int("_root", -1), f.int("_first")
    cost = f.array("_cost", (None,), lo=0.0, hi=np.inf, inf=True)
    tau = f.array("_tau", (len(cost),), np.int64, lo=-1, hi=MAX_INT)
    parent = f("_parent")
    if not isinstance(parent, dict):
        f.fail("_parent", f"must be a dict, got {_show(parent)}")
    settled = [
        integer(x, f"{f.at('settled')}[{i}]") for i, x in enumerate(items(f("settled"), f.at("settled")))
    ]
    delays = items(f("settle_delays"), f.at("settle_delays"))
    for i, d in enumerate(delays):
        integer(d, f"{f.at('settle_delays')}[{i}]")
    f.int("forced")
    if settled != sorted(settled) or len(delays) != len(settled):
        f.fail("settled", "must be increasing, with one settle delay each")
    if t < 0:  # not started: as the constructor leaves it
        fresh = SwitchViterbi(C, H)
        if (root, first, len(cost), parent, settled) != (fresh._root, fresh._first, 0, {}, []):
            f.fail("t", "is -1 (not started), but the recursion has state")
        return
    if not (root < t and first <= t and t - first <= H and len(cost) == t - first + 1):
        f.fail(
            "_cost", f"must hold the {H + 1} or fewer live states from _first to t (t={t}, _first={first})"
        )
    if not (np.isfinite(cost).any() and cost.min() == 0.0):
        f.fail("_cost", "must be normalised (its least cost 0)")
    if set(parent) != set(range(root + 1, t + 1)):
        f.fail("_parent", f"must hold the nodes after the root {root} up to t={t}")
    for k, p in parent.items():
        integer(p, f"{f.at('_parent')}[{k}]", -1, k - 1)
    if len(tau) and tau.max() >= t:
        f.fail("_tau", f"must hold switch times before t = {t}")


def _series(f: _Fields, s: Any, keep: int, size: int, n: int) -> None:
    f.equal("keep", keep)
    data = f.array("data", (size,), lo=-HUGE)
    start = f.int("start")
    f.equal("n", n, "the frames whose speed is known")
    if not start <= n <= start + size:
        f.fail("start", f"must be within the {size} values kept before n={n}, got {start}")
    array(data[: n - start], f.at("data"), (None,), lo=0.0)  # speeds


def _idle(f: _Fields, r: Any, threshold: float, min_idle: int, n: int) -> None:
    f.equal("threshold", threshold)
    f.equal("min_idle", min_idle)
    f.equal("next", n, "the frames whose speed is known")
    run = f.int("run_start", hi=max(n - 1, 0), none=True)
    if f.flag("confirmed") and (run is None or n - run < min_idle):
        f.fail("confirmed", "is True without an idle run of min_idle frames")


_ORDER = {"idle_end": 0, "boundary": 1, "idle_start": 2}


def _assembler(f: _Fields, a: Any, seg: Any, fs: Any, lo: int, n: int) -> None:
    if not same(f("fs"), fs):
        f.fail("fs", "must be its segmenter's frame settings")
    get = f("get_frames")
    if getattr(get, "__self__", None) is not seg or getattr(get, "__name__", None) != "_get_frames":
        f.fail("get_frames", "must be its own segmenter's _get_frames")
    f.int("cursor", lo, n)
    f.flag("idle_open")
    events = items(f("_events"), f.at("_events"))
    for i, ev in enumerate(events):
        what = f"{f.at('_events')}[{i}]"
        if not (isinstance(ev, tuple) and len(ev) == 3):
            fail(what, f"must be (frame, order, kind), got {_show(ev)}")
        integer(ev[0], what, 0, n + 1)
        if _ORDER.get(text(ev[2], what, choices=tuple(_ORDER))) != ev[1] or isinstance(ev[1], bool):
            fail(what, f"must be ordered as its kind {ev[2]!r} is ({_ORDER[ev[2]]}), got {_show(ev[1])}")
    if any(events[(i - 1) // 2] > events[i] for i in range(1, len(events))):
        f.fail("_events", "must be a heap (ordered by frame and kind)")


def _frames_in(dq: Any, what: str, maxlen: int, count: int, width: int | None, limit: float) -> None:
    """A deque of the last ``count`` frames (at most ``maxlen``), each (width,) within +-limit."""
    if not isinstance(dq, deque) or dq.maxlen != maxlen or len(dq) != min(count, maxlen):
        fail(
            what,
            f"must be a deque of the last {min(count, maxlen)} frames (maxlen {maxlen}), got {_show(dq)}",
        )
    for i, x in enumerate(dq):
        array(x, f"{what}[{i}]", (width,), lo=-limit, hi=limit)


def segmenter_state(f: _Fields, seg: Any) -> None:
    from .segmentation import OnlineSegmenter
    from .segmentation.segmenter import _Series

    cfg = f.obj("config", SEGMENTER_CONFIG)
    rate = f.num("rate", positive=True)
    D = f.int("n_features", 1, none=True)
    n = f.int("n_frames")
    fs = _settings(f"{f.cls} config and rate", lambda: cfg.frames(float(rate)))
    if not same(f("fs"), fs):
        f.fail("fs", f"must be what its config gives at {rate:g} Hz ({fs})")
    reach, cap, keep = OnlineSegmenter.layout(fs)
    for attr, v in (("_reach", reach), ("_cap", cap), ("_keep", keep)):
        f.equal(attr, v)
    finished = f.flag("_finished")
    smoothed = n if finished else max(0, n - fs.smooth_half)
    s = f.obj("_smooth", SERIES)
    _check(SERIES, s, lambda g: _series(g, s, keep, _Series.capacity(keep), smoothed))
    # a segmenter made afresh (its buffers are the size of the loaded ones): the rest must be as in it
    ref = _settings(f"{f.cls} config and rate", lambda: OnlineSegmenter(D, float(rate), cfg))
    if D is None and n:
        f.fail("n_features", f"is None after {n} frames")
    L = cfg.max_abs_value
    kept = items(f("_frames"), f.at("_frames"))
    start = f.int("_frames_start", hi=n)
    if start + len(kept) != n:
        f.fail("_frames", f"must hold the frames from _frames_start={start} to n_frames={n}")
    for i, x in enumerate(kept):
        array(x, f"{f.at('_frames')}[{i}]", (D,), lo=-L, hi=L)
    for attr in ("_xhist", "_xspan"):
        _frames_in(f(attr), f.at(attr), getattr(ref, attr).maxlen, n, D, L)
    Z = None if D is None else D * (2 if cfg.position_weight > 0 else 1)  # the segmented signal's width
    _frames_in(f("_zhist"), f.at("_zhist"), ref._zhist.maxlen, n, Z, HUGE)
    r = f.obj("_idle", IDLE)
    _check(IDLE, r, lambda g: _idle(g, r, cfg.idle_speed, fs.min_idle, smoothed))
    a = f.obj("_asm", ASSEMBLER)
    _check(ASSEMBLER, a, lambda g: _assembler(g, a, seg, fs, start, n))
    f.int("_moving", hi=n)
    windows, viterbi = f.obj("_windows", WINDOWS, none=True), f.obj("_viterbi", VITERBI, none=True)
    calib = f.int("_calib_frame", hi=max(n - 1, 0), none=True)
    sigma, C = f.num("sigma_", none=True, positive=True), f.num("switch_cost_", none=True, positive=True)
    kl = f.int("_kl_start", hi=n)
    held = items(f("_held"), f.at("_held"), (deque,))
    if f("_held").maxlen != ref._held.maxlen:
        f.fail("_held", f"must be a deque of maxlen {ref._held.maxlen}")
    Y = None if Z is None else Z * fs.embed_dim  # an embedded vector's width
    for i, h in enumerate(held):
        what = f"{f.at('_held')}[{i}]"
        if not (isinstance(h, tuple) and len(h) == 2):
            fail(what, f"must be (frame, embedded vector), got {_show(h)}")
        integer(h[0], what, max(fs.first_embedded, s.start), n - 1)
        array(h[1], what, (Y,))
    if any(h1[0] != h0[0] + 1 for h0, h1 in zip(held, held[1:], strict=False)) or (
        held and not finished and held[-1][0] != n - 1
    ):
        f.fail("_held", "must hold consecutive frames up to the last one")
    pending = [
        integer(b, f"{f.at('_pending')}[{i}]", 0, n)
        for i, b in enumerate(items(f("_pending"), f.at("_pending")))
    ]
    if pending != sorted(pending):
        f.fail("_pending", "must be in frame order")
    if len({windows is None, viterbi is None, calib is None, sigma is None, C is None}) != 1:
        f.fail(
            "_windows", "and _viterbi, _calib_frame, sigma_ and switch_cost_ are set together, at calibration"
        )
    if windows is None:
        if kl != 0:
            f.fail("_kl_start", "must be 0 before calibration")
        return
    if held and not finished:
        f.fail("_held", "must be empty once calibrated (the held frames were replayed)")
    want = {"n_dims": Y, "window": fs.window, "horizon": fs.horizon, "sigma": sigma}
    for attr, v in want.items():
        if getattr(windows, attr) != v:
            f.fail("_windows", f"{attr} must be {v} (its segmenter's), got {getattr(windows, attr)!r}")
    if windows.t != n - 1 - kl:
        f.fail("_windows", f"t must be n_frames - 1 - _kl_start = {n - 1 - kl}, got {windows.t}")
    t = windows.t if windows.t >= fs.window - 1 else -1
    want = {"switch_cost": float(C), "horizon": fs.horizon, "max_pending": 10 * fs.horizon, "t": t}
    for attr, v in want.items():
        if getattr(viterbi, attr) != v:
            f.fail("_viterbi", f"{attr} must be {v} (its segmenter's), got {getattr(viterbi, attr)!r}")
    if t >= 0 and not finished:  # the live paths: what the next frames walk
        _live_paths(viterbi, fs)


def _live_paths(v: Any, fs: Any) -> None:
    """The recursion's live states start where the window stream's do, and each descends from the root."""
    what = "SwitchViterbi"
    if v._first != max(fs.window - 1, v.t - fs.horizon):
        fail(f"{what}._first", f"must be the oldest live state, {max(fs.window - 1, v.t - fs.horizon)}")
    # A live state may have switched last before the root: when the root is forced forward
    # (max_pending), a state that has not switched since stays live (markov seed 5, frame 1666).
    if v._tau[-1] != v.t - 1:
        fail(f"{what}._tau", f"must end with the newest switch time, t - 1 = {v.t - 1}")
    known = {v._root}
    for x in set(v._tau.tolist()):
        path = []
        while x not in known and x > v._root:  # a walk back to the root or past it (pruned history)
            path.append(x)
            try:
                parent = v._parent[x]
            except (KeyError, IndexError, TypeError):
                fail(f"{what}._parent", f"has no parent for switch time {x}")
            if not parent < x:  # a parent is an earlier switch: anything else would walk forever
                fail(f"{what}._parent", f"gives switch time {x} the parent {parent}, not an earlier one")
            x = parent
        known.update(path)


# --------------------------------------------------------------------------------- the library
def library_state(f: _Fields, lib: Any) -> None:
    cfg = f.obj("config", LIBRARY_CONFIG)
    f.num("rate", positive=True)
    K = f.int("n_features", 1, none=True)
    n_obs = f.int("n_observed")
    nodes = f("nodes_")
    if not isinstance(nodes, dict) or list(nodes) != list(range(-1, len(nodes) - 1)):
        f.fail("nodes_", "must map the root (-1) and primitives 0, 1, ... in order to their nodes")
    width = None if K is None else K * (2 if cfg.direction_scale > 0 else 1)  # poses and directions
    seen: set[int] = set()
    for nid, node in nodes.items():
        instance(node, f"{f.at('nodes_')}[{nid}]", NODE)
    for nid, node in nodes.items():
        _check(NODE, node, lambda g, nid=nid, node=node: _node(g, node, nid, nodes, cfg, width, n_obs, seen))
    if K is None and (len(nodes) > 1 or nodes[-1].exemplars):
        f.fail("n_features", "is None, but the library holds segments")
    for nid, node in nodes.items():  # parents and children agree
        if any(nodes[c].parent != nid for c in node.children):
            f.fail("nodes_", f"node {nid} has a child whose parent is another node")
        if nid != -1 and nid not in nodes[node.parent].children:
            f.fail("nodes_", f"node {nid} is not among its parent {node.parent}'s children")
    reached, todo = set(), [-1]  # the tree: every node once from the root
    while todo:
        nid = todo.pop()
        if nid in reached:
            f.fail("nodes_", f"is not a tree: node {nid} is reached twice")
        reached.add(nid)
        todo += nodes[nid].children
    if reached != set(nodes):
        f.fail("nodes_", "is not a tree: some nodes are not reached from the root")


def _node(
    f: _Fields, node: Any, nid: int, nodes: dict, cfg: Any, width: int | None, n_obs: int, seen: set
) -> None:
    root = nid == -1
    f.equal("id", nid, "its key in nodes_")
    parent = f.int("parent", -1, none=True)
    if root != (parent is None) or (parent is not None and (parent == nid or parent not in nodes)):
        f.fail("parent", f"must be None for the root and another node for a primitive, got {parent!r}")
    for i, c in enumerate(items(f("children"), f.at("children"))):
        if integer(c, f"{f.at('children')}[{i}]", 0) not in nodes:
            f.fail("children", f"must be nodes of the library, got {c}")
    ex = items(f("exemplars"), f.at("exemplars"))
    cap = cfg.max_unknown if root else cfg.max_exemplars
    if len(ex) > cap or (not root and not ex):
        f.fail("exemplars", f"must be {'at most' if root else '1 to'} {cap} segments, got {len(ex)}")
    for i, e in enumerate(ex):
        instance(e, f"{f.at('exemplars')}[{i}]", EXEMPLAR)
        if id(e) in seen:
            f.fail("exemplars", "holds a segment that another node holds too")
        seen.add(id(e))
        _check(EXEMPLAR, e, lambda g, e=e: _exemplar(g, e, cfg, width, n_obs))
    n = len(ex)
    cross = f.array("cross", (n, n))
    if n and (np.diagonal(cross) != [e.self_ll for e in ex]).any():
        f.fail("cross", "must hold each segment's own log-likelihood on its diagonal")
    f.array("member_ll", (n,))
    model = f("model")
    if root and model is not None:
        f.fail("model", "must be None for the root")
    if not root:
        instance(model, f.at("model"), MODELS[cfg.model])
        if _features(model) != width:
            f.fail("model", f"must be a trained model of {width} features, got {_features(model)}")
    for attr in ("accept", "radius"):  # thresholds, only compared (accept_sigmas etc. may make them huge)
        f.num(attr, lo=-np.inf, hi=np.inf)
    f.int("version")
    f.int("formed_at", -1, max(n_obs - 1, -1))
    f.int("added_since_training")
    labels = f("labels")
    if not isinstance(labels, Counter) or not all(
        isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= MAX_INT
        for k, v in labels.items()
    ):
        f.fail("labels", f"must count labels (strings) by integers, got {_show(labels)}")


def _exemplar(f: _Fields, e: Any, cfg: Any, width: int | None, n_obs: int) -> None:
    x = f.array("frames", (None, width))
    if len(x) < cfg.min_frames:
        f.fail("frames", f"must be at least min_frames={cfg.min_frames} frames, got {len(x)}")
    model = f.obj("model", GAUSSIAN)
    if _features(model) != width:
        f.fail("model", f"must be a trained model of {width} features, got {_features(model)}")
    f.num("self_ll")
    f.int("index", hi=max(n_obs - 1, 0))
    f.text("label", none=True)


# --------------------------------------------------------------------------------- the learner
_SEGMENT_KEYS = {"start", "end", "idle", "primitive", "formed", "label", "skipped"}
_TABLE_KEYS = {"frame", "segment", "sequence", "transmat", "trained"}


def learner_state(f: _Fields, lr: Any) -> None:
    from .learner import IncrementalHHMMLearner

    c = f.obj("config", LEARNER_CONFIG)
    lib, seg = f.obj("library", LIBRARY), f.obj("segmenter", SEGMENTER)
    up, sq = f.obj("upper", UPPER), f.obj("sequences", SEQUENCES)
    if seg.config != c.segmenter or seg.rate != c.rate:
        f.fail("segmenter", "must have the settings of the learner's config")
    if lib.config != c.library or lib.rate != c.rate:
        f.fail("library", "must have the settings of the learner's config")
    ref = _settings(f"{f.cls} settings", lambda: IncrementalHHMMLearner(c))
    for attr in ("new_state_prob", "min_visits", "min_prob", "prune", "n_iter"):
        if getattr(up, attr) != getattr(ref.upper, attr):
            f.fail(
                "upper",
                f"{attr} must be {getattr(ref.upper, attr)!r} (the learner's), got {getattr(up, attr)!r}",
            )
    M = lib.n_primitives
    if up.n_states != M:
        f.fail("upper", f"must have one state per primitive ({M}), got {up.n_states}")
    n = f.int("n_frames")
    D, L = seg.n_features, c.segmenter.max_abs_value
    if n != seg.n_frames:
        f.fail("n_frames", f"{n} disagrees with its segmenter's {seg.n_frames}")
    if f.flag("finished") != seg._finished:
        f.fail("finished", "must agree with its segmenter's")
    if lib.n_features not in (None, D):
        f.fail("library", f"must take frames of {D} features, got {lib.n_features}")
    segments = items(f("segments"), f.at("segments"))
    if len(segments) != lib.n_observed:
        f.fail("segments", f"must hold one record per segment the library observed ({lib.n_observed})")
    end = 0
    for i, s in enumerate(segments):
        what = f"{f.at('segments')}[{i}]"
        if not isinstance(s, dict) or not _SEGMENT_KEYS - {"skipped"} <= set(s) <= _SEGMENT_KEYS:
            fail(what, f"must be a record of {sorted(_SEGMENT_KEYS)}, got {_show(s)}")
        if integer(s["start"], f"{what}.start") != end:
            fail(f"{what}.start", f"must be where the segment before ends ({end})")
        end = integer(s["end"], f"{what}.end", end + 1, n)
        flag(s["idle"], f"{what}.idle")
        integer(s["primitive"], f"{what}.primitive", 0, M - 1, none=True)
        integer(s["formed"], f"{what}.formed", 0, M - 1, none=True)
        text(s["label"], f"{what}.label", none=True)
        text(s.get("skipped"), f"{what}.skipped", none=True)
    if f.int("_labels_start") != end or seg._asm.cursor != end:
        f.fail("_labels_start", f"and its segmenter's cursor must be where the last segment ends ({end})")
    labels = items(f("_labels"), f.at("_labels"))
    if len(labels) != n - end:
        f.fail(
            "_labels", f"must hold a label (or None) for each of the {n - end} frames since the last segment"
        )
    for i, lab in enumerate(labels):
        text(lab, f"{f.at('_labels')}[{i}]", none=True)
    history = items(f("history"), f.at("history"), (deque, list))  # lists: files written before deques
    if len(history) > len(segments):
        f.fail("history", "holds more segments than the learner saw")
    for k, x in enumerate(history):
        s = segments[len(segments) - len(history) + k]
        array(x, f"{f.at('history')}[{k}]", (s["end"] - s["start"], D), lo=-L, hi=L)
    recent = items(f("_recent"), f.at("_recent"), (deque, list))
    if len(recent) > n:
        f.fail("_recent", f"holds more frames than the {n} observed")
    for k, x in enumerate(recent):
        array(x, f"{f.at('_recent')}[{k}]", (D,), lo=-L, hi=L)
    pending, velocity = f("_pending_prediction"), f("_velocity_prediction")
    for attr, v in (("_pending_prediction", pending), ("_velocity_prediction", velocity)):
        if v is not None:
            array(v, f.at(attr), (D,), lo=-PREDICTION_BOUND, hi=PREDICTION_BOUND)
    if pending is not None and (not recent or velocity is None):
        f.fail("_pending_prediction", "needs the frame it was made from and its velocity prediction")
    p = f("prediction")
    if not isinstance(p, dict) or set(p) != {"n", "sse", "copy_sse", "velocity_sse"}:
        f.fail("prediction", f"must be a record of n, sse, copy_sse and velocity_sse, got {_show(p)}")
    integer(p["n"], f"{f.at('prediction')}.n", hi=n)
    for k in ("sse", "copy_sse", "velocity_sse"):
        number(p[k], f"{f.at('prediction')}.{k}", lo=0.0)
    if not isinstance(f("_traj"), dict):  # a cache, emptied on load
        f.fail("_traj", "must be a dict")
    for i, t in enumerate(items(f("tables"), f.at("tables"))):
        _table(t, f"{f.at('tables')}[{i}]", n, len(segments), M)
    on = f.obj("online", ONLINE, none=True)  # None: a file from before it (a new one on load)
    if on is not None:
        if (on.restart, on.upper_weight) != (c.online_restart, c.online_upper_weight):
            f.fail("online", "must have the settings of the learner's config")
        if on._n != n:
            f.fail("online", f"must hold a label for each of the {n} frames observed, got {on._n}")
        if n and int(on._labels[:n].max()) >= M:
            f.fail("online", f"labels a frame with a primitive the library does not have ({M})")
        if len(on._n_states) > M:
            f.fail("online", f"holds the state of {len(on._n_states)} primitives, the library has {M}")
        if any(len(x) != D for x in on._recent):
            f.fail("online", f"holds frames of the wrong width (the learner's are {D})")
    rows = sq._rows
    if rows and (len(rows[0]) > M + 1 or (len(rows) > 1 and len(rows[0]) > M)):
        f.fail("sequences", f"holds scores of {len(rows[0])} primitives, the library has {M}")


def _table(t: Any, what: str, n: int, n_segments: int, M: int) -> None:
    keys = set(t) if isinstance(t, dict) else set()
    if not _TABLE_KEYS <= keys <= _TABLE_KEYS | {"ids"}:
        fail(what, f"must be a record of {sorted(_TABLE_KEYS)} (and ids), got {_show(t)}")
    integer(t["frame"], f"{what}.frame", hi=n)
    integer(t["segment"], f"{what}.segment", -1, n_segments - 1)
    for k, pid in enumerate(items(t["sequence"], f"{what}.sequence")):
        integer(pid, f"{what}.sequence[{k}]", 0, M - 1)
    N = stochastic(t["transmat"], f"{what}.transmat", (None, None)).shape[0]
    stochastic(t["transmat"], f"{what}.transmat", (N, N))
    array(t["trained"], f"{what}.trained", (N,), bool)
    if "ids" in t:
        ids = items(t["ids"], f"{what}.ids")
        if len(ids) != N:
            fail(f"{what}.ids", f"must name the table's {N} states, got {len(ids)}")
        for k, pid in enumerate(ids):
            integer(pid, f"{what}.ids[{k}]", 0, M - 1)
    elif N > M:
        fail(f"{what}.transmat", f"has {N} states, the library {M} primitives")


# ------------------------------------------------------------------------------- entry point
def _check(name: str, obj: Any, check) -> None:
    f = _Fields(name, obj)
    check(f)
    f.done()


def check_loaded(name: str, obj: Any) -> None:
    """Check a loaded object: its settings as its constructor checks them, its state as its methods keep it.

    Raises
    ------
    FormatError
        Naming the class and attribute, and what is wrong with its value.
    """
    cls = type(obj)
    if dataclasses.is_dataclass(cls):
        for fd in dataclasses.fields(cls):
            if fd.name not in vars(obj) and fd.default is dataclasses.MISSING:
                fail(name.split(":")[1], f"has no {fd.name}")
        post = getattr(obj, "__post_init__", None)
        if post is not None:  # the configs check their own fields
            try:
                post()
            except (TypeError, ValueError, OverflowError) as exc:
                fail(name.split(":")[1], f"settings are not valid: {exc}")
    saved = getattr(cls, "_saved", None)
    if saved is not None and saved.check is not None:  # the class names its check (hhmm_gym.saving)
        _check(name, obj, lambda f: saved.check(f, obj))
