"""The primitive library's caches give the uncached numbers and stay bounded over a long stream."""

from __future__ import annotations

import numpy as np

from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary


def _movement(rng: np.random.Generator, K: int) -> tuple[np.ndarray, np.ndarray]:
    return 3 * rng.normal(size=K), 3 * rng.normal(size=K)


def _repetition(mv: tuple[np.ndarray, np.ndarray], rng: np.random.Generator) -> np.ndarray:
    a, b = mv
    T = int(rng.integers(30, 45))
    s = np.linspace(0, 1, T)[:, None]
    return a + (b - a) * (0.5 - 0.5 * np.cos(np.pi * s)) + rng.normal(scale=0.02, size=(T, len(a)))


def _grown(n_movements: int, reps: int, seed: int = 0) -> PrimitiveLibrary:
    rng = np.random.default_rng(seed)
    moves = [_movement(rng, 8) for _ in range(n_movements)]
    lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(max_exemplars=6, retrain_every=2))
    for _ in range(reps):
        for mv in moves:
            lib.observe(_repetition(mv, rng))
    return lib


def test_stacked_frames_are_the_exemplars_frames_and_the_cache_stays_bounded() -> None:
    lib = _grown(4, 12)
    cache = lib.__dict__["_stack_cache"]
    assert len(cache) <= 2 * len(lib.nodes_) + 8
    for node in lib.nodes_.values():
        if not node.exemplars:
            continue
        X, offsets = lib._stacked(node.exemplars)
        np.testing.assert_array_equal(X, np.concatenate([e.frames for e in node.exemplars]))
        assert offsets[-1] == len(X)


def test_cached_child_distances_equal_fresh_ones_and_keep_one_entry_per_child() -> None:
    lib = _grown(4, 12)
    root = lib.nodes_[-1]
    assert root.children, "the constructed stream forms primitives"
    exemplars = [e for n in lib.nodes_.values() for e in n.exemplars]
    ids_ever = max(lib.primitives) + 2  # ids are reused after a merge; a few more may have been given
    for ex in exemplars:
        cache = ex.__dict__.get("_child_cache", {})
        assert all(key[0] == cid for cid, (key, _) in cache.items())
        assert len(cache) <= ids_ever  # one entry per child id: a retrained child replaces its old one
    for ex in exemplars[:10]:
        for cid in root.children:
            cached = lib._child_distance(ex, cid)
            ex.__dict__.pop("_child_cache", None)
            lib.__dict__.pop("_exemplar_banks", None)
            assert lib._child_distance(ex, cid) == cached


def test_the_same_stream_gives_the_same_library_with_caches_dropped_midway() -> None:
    """Caches never change a decision: dropping them all half-way gives the same recognitions."""
    rng = np.random.default_rng(3)
    moves = [_movement(rng, 8) for _ in range(3)]
    stream = [_repetition(mv, rng) for _ in range(10) for mv in moves]
    runs = []
    for drop in (False, True):
        lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(max_exemplars=6, retrain_every=2))
        out = []
        for k, x in enumerate(stream):
            if drop and k == len(stream) // 2:
                for cache in ("_stack_cache", "_exemplar_banks", "_pair_ll"):
                    lib.__dict__.pop(cache, None)
                for n in lib.nodes_.values():
                    for e in n.exemplars:
                        e.__dict__.pop("_child_cache", None)
            r = lib.observe(x)
            out.append((r.primitive, r.formed, r.merged))
        runs.append((out, lib.n_primitives))
    assert runs[0] == runs[1]
    assert runs[0][1] >= 2


def test_exemplar_pair_scores_are_the_uncached_scores_and_dead_pairs_are_dropped() -> None:
    lib = _grown(4, 12)
    nodes = [n for n in lib.nodes_.values() if len(n.exemplars) >= 2]
    for node in nodes:
        for ex in node.exemplars[:3]:
            cached = lib._exemplar_scores(ex, node.exemplars)
            np.testing.assert_array_equal(cached, lib._under(ex.model, node.exemplars))
            assert all((ex.index, e.index) in lib.__dict__["_pair_ll"] for e in node.exemplars)
    # a long stream: exemplars leave the nodes (max_exemplars), their pairs leave the cache
    lib._pair_ll_limit = 10
    ex = nodes[0].exemplars[0]
    cache = lib.__dict__["_pair_ll"]
    new = [e for n in nodes for e in n.exemplars if (ex.index, e.index) not in cache][:1]
    assert new, "a pair not scored yet"
    lib._exemplar_scores(ex, new)  # a miss: the cache is over its limit and prunes
    live = {e.index for n in lib.nodes_.values() for e in n.exemplars}
    assert all(i in live and j in live for i, j in lib.__dict__["_pair_ll"])
    assert lib.n_observed > len(live)  # some exemplars had left: their pairs were there to drop
