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
            assert lib._child_distance(ex, cid, lib._child_key(cid)) == cached  # the key given by a caller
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
                for cache in ("_stack_cache", "_exemplar_banks", "_pair_ll", "_train_cache"):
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


def _merge_back_stream(seed: int = 3) -> list[np.ndarray]:
    """Three movements, every other repetition noisy: clusters form from a primitive and merge back."""
    rng = np.random.default_rng(seed)
    moves = [_movement(rng, 8) for _ in range(3)]
    out = []
    for k in range(20):
        for mv in moves:
            a, b = mv
            T = int(rng.integers(30, 45))
            s = np.linspace(0, 1, T)[:, None]
            noise = 0.02 if k % 2 else 0.2
            out.append(a + (b - a) * (0.5 - 0.5 * np.cos(np.pi * s)) + rng.normal(scale=noise, size=(T, 8)))
    return out


def test_a_cached_training_is_the_training_it_replaces(monkeypatch) -> None:
    """The same stream with the training cache and with it emptied before every training: the same
    recognitions, and the same model, threshold and radius at every node; and the cache was used."""
    stream = _merge_back_stream()
    hits = []
    trained = PrimitiveLibrary._trained

    def counting(self, exemplars):
        key = tuple(map(id, (self.config, *exemplars)))  # the objects the entry is for (_kept)
        hits.append(key in self.__dict__.get("_train_cache", {}))
        return trained(self, exemplars)

    def uncached(self, exemplars):
        self.__dict__.pop("_train_cache", None)
        return trained(self, exemplars)

    libs, runs = [], []
    for patch in (counting, uncached):
        monkeypatch.setattr(PrimitiveLibrary, "_trained", patch)
        lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(max_exemplars=8, retrain_every=2))
        runs.append([tuple(lib.observe(x))[:1] + (lib.n_primitives,) for x in stream])
        libs.append(lib)
    assert any(hits), "the constructed stream retrains a list of exemplars it trained before"
    assert runs[0] == runs[1]
    cached, fresh = libs
    assert cached.primitives == fresh.primitives
    for pid in cached.primitives:
        a, b = cached.nodes_[pid], fresh.nodes_[pid]
        assert (a.accept, a.radius) == (b.accept, b.radius)
        for name in ("startprob_", "transmat_", "means_", "covars_"):
            np.testing.assert_array_equal(getattr(a.model, name), getattr(b.model, name))
    cache = cached.__dict__["_train_cache"]
    assert len(cache) <= 2 * len(cached.nodes_) + 8


def _distance(lib: PrimitiveLibrary, ex, cid: int, key: tuple) -> float:
    """``_child_distance`` worked out afresh (no cache): the symmetrised per-frame likelihood gap."""
    theirs = lib._exemplar_bank(cid, key).log_likelihood(ex.frames) / len(ex.frames)
    kids = lib.nodes_[cid].exemplars
    mine = lib._exemplar_scores(ex, kids)
    selfs = np.array([e.self_ll for e in kids])
    return float(np.mean(0.5 * ((ex.self_ll - theirs) + (selfs - mine))))


def _nearest_child(lib: PrimitiveLibrary, ex, keys: dict, stamps: np.ndarray) -> float:
    """The distance to the nearest child from the row kept on the exemplar, every distance asked."""
    row = lib._child_row(ex, keys, stamps)
    lib._fill_row(ex, keys, row, -np.inf)
    return float(row[0].min())


def test_the_nearest_child_kept_on_an_exemplar_is_the_fresh_minimum_all_along_a_stream() -> None:
    rng = np.random.default_rng(3)
    lib = PrimitiveLibrary(rate=30.0)
    checked = 0
    for _ in range(12):  # each movement repeated in a run of its own: the root gets a child each
        mv = _movement(rng, 8)
        for _ in range(6):
            lib.observe(_repetition(mv, rng))
            root = lib.nodes_[-1]
            if not root.children:
                continue
            keys = {c: lib._child_key(c) for c in root.children}
            stamps = lib._child_stamps(keys)
            for ex in root.exemplars:
                fresh = min(_distance(lib, ex, c, keys[c]) for c in root.children)
                assert _nearest_child(lib, ex, keys, stamps) == fresh
                checked += 1
    assert checked > 500 and len(lib.nodes_[-1].children) >= 10
    # a stamp changes exactly when the child's key does
    keys = {c: lib._child_key(c) for c in lib.nodes_[-1].children}
    again = lib._child_stamps(keys)
    assert np.array_equal(again, lib._child_stamps(dict(keys)))
    first = next(iter(keys))
    keys[first] = (*keys[first][:2], ())
    assert (lib._child_stamps(keys) != again).tolist() == [True] + [False] * (len(keys) - 1)


def _full_separated(lib: PrimitiveLibrary, idx, rest, h: float, rows) -> bool:
    """The clustering's separation test with every child distance asked (the reference)."""
    rows.prepare(idx)  # the children's keys and stamps
    near = np.array([_nearest_child(lib, rows.node.exemplars[i], rows.keys, rows.stamps) for i in idx])
    seps = near if rest is None else np.minimum(rest, near)
    return bool(h < lib.config.tightness * float(np.mean(seps)))


def test_the_separation_test_asks_few_child_distances_and_answers_as_all_of_them_do() -> None:
    from hhmm_gym.primitives.growth import _Rows

    rng = np.random.default_rng(5)
    lib = PrimitiveLibrary(rate=30.0)
    for _ in range(14):  # each movement in a run of its own: the root gets a child each
        mv = _movement(rng, 8)
        for _ in range(6):
            lib.observe(_repetition(mv, rng))
    lib.observe(_repetition(_movement(rng, 8), rng))  # a new movement's first repetition: at the root
    root = lib.nodes_[-1]
    assert len(root.children) >= 10 and len(root.exemplars) >= 3
    D = root.distances()
    n = len(root.exemplars)
    answers = []
    for trial in range(100):
        for ex in root.exemplars:  # forget every row: each trial starts from nothing asked
            ex.__dict__.pop("_near_cache", None)
        rows = _Rows(lib, root)  # shared by the candidates of one clustering, as there
        for _ in range(3):
            idx = np.sort(rng.choice(n, size=int(rng.integers(1, n + 1)), replace=False))
            out = np.setdiff1d(np.arange(n), idx)
            rest = D[np.ix_(idx, out)].mean(axis=1) if len(out) else None
            near = np.array(
                [min(lib._child_distance(root.exemplars[i], c) for c in root.children) for i in idx]
            )
            mean_sep = float(np.mean(near if rest is None else np.minimum(rest, near)))
            h = lib.config.tightness * mean_sep * float(rng.uniform(0.5, 1.5))  # about the boundary
            fast = lib._separated(idx, rest, h, rows)
            answers.append(fast)
            assert fast == (h < lib.config.tightness * mean_sep), trial
    assert 0 < sum(answers) < len(answers)  # both answers were tested


def test_a_library_grown_with_the_short_separation_test_is_the_one_grown_with_the_full_one(
    monkeypatch,
) -> None:
    from hhmm_gym.primitives.growth import _Growth

    def grow() -> PrimitiveLibrary:
        rng = np.random.default_rng(8)
        moves = [_movement(rng, 8) for _ in range(16)]
        lib = PrimitiveLibrary(rate=30.0)
        for k in range(120):  # runs of one movement, then a mix: children form at the root and in primitives
            mv = moves[k // 6] if k < 96 else moves[int(rng.integers(len(moves)))]
            lib.observe(_repetition(mv, rng))
        return lib

    asked = [0]
    bank = _Growth._exemplar_bank

    def counted(self, cid, key):  # asked once per distance worked out (not for a cached one)
        asked[0] += 1
        return bank(self, cid, key)

    monkeypatch.setattr(_Growth, "_exemplar_bank", counted)
    short = grow()
    asked_short, asked[0] = asked[0], 0
    monkeypatch.setattr(_Growth, "_separated", _full_separated)
    full = grow()
    assert asked_short < 0.8 * asked[0]  # 1083 against 1592: clusters that fail stop at a near child
    assert short.n_primitives == full.n_primitives >= 6
    for pid in full.primitives:
        a, b = short.nodes_[pid], full.nodes_[pid]
        assert (a.parent, [e.index for e in a.exemplars]) == (b.parent, [e.index for e in b.exemplars])
        assert a.accept == b.accept
    assert [e.index for e in short.nodes_[-1].exemplars] == [e.index for e in full.nodes_[-1].exemplars]


def _rerecognise_scoring_all(lib: PrimitiveLibrary, pid: int) -> list[int]:
    """Re-recognition with every root segment scored under every primitive (the reference)."""
    root = lib.nodes_[-1]
    if not root.exemplars or pid not in lib.nodes_:
        return []
    X, offsets = lib._stacked(root.exemplars)
    per = lib._bank_scores(X, offsets)
    pos = lib.primitives.index(pid)
    ok = per >= np.array([lib.nodes_[q].accept for q in lib.primitives])[None, :]
    take = ok[:, pos].copy()
    for i in np.flatnonzero(take):
        take[i] = lib._pick(per[i], ok[i], root.exemplars[i].frames, root.exemplars[i]) == pos
    room = lib.config.max_exemplars - len(lib.nodes_[pid].exemplars)
    idx = np.flatnonzero(take)
    if room < len(idx):
        take[idx[: len(idx) - max(room, 0)]] = False
    if not take.any():
        return []
    moved = root.remove(~take)
    lib._adopt(lib.nodes_[pid], moved)
    return [e.index for e in moved]


def test_re_recognition_scores_only_what_the_new_primitive_accepts_and_takes_the_same(monkeypatch) -> None:
    from hhmm_gym.primitives.merging import _Merging

    def grow() -> tuple[PrimitiveLibrary, list]:
        rng = np.random.default_rng(2)
        moves = [_movement(rng, 8) for _ in range(6)]
        lib = PrimitiveLibrary(rate=30.0)
        recs = []
        for k in range(60):  # a mix from the start: repetitions wait at the root until a cluster forms
            x = _repetition(moves[int(rng.integers(len(moves)))], rng)
            recs.append(lib.observe(x + (0.3 * rng.normal(size=8) if k % 5 == 0 else 0.0)))
        return lib, [(r.primitive, r.formed, r.merged, r.adopted) for r in recs]

    short, short_recs = grow()
    monkeypatch.setattr(_Merging, "_rerecognise", _rerecognise_scoring_all)
    full, full_recs = grow()
    assert short_recs == full_recs
    assert sum(len(a or []) for *_, a in full_recs) > 0  # segments were taken in
    assert short.primitives == full.primitives
    for pid in full.primitives:
        assert [e.index for e in short.nodes_[pid].exemplars] == [e.index for e in full.nodes_[pid].exemplars]


def test_a_nan_child_distance_fails_the_separation_test_as_before_and_ends(monkeypatch) -> None:
    """A NaN distance made the minimum over the children NaN and the cluster fail; it still does
    (and the search does not take a NaN for a distance not asked yet)."""
    from hhmm_gym.primitives.growth import _Growth, _Rows

    rng = np.random.default_rng(5)
    lib = PrimitiveLibrary(rate=30.0)
    for _ in range(6):
        mv = _movement(rng, 8)
        for _ in range(6):
            lib.observe(_repetition(mv, rng))
    lib.observe(_repetition(_movement(rng, 8), rng))
    root = lib.nodes_[-1]
    assert len(root.children) >= 3 and root.exemplars
    bad = root.children[-1]
    real = _Growth._child_distance
    monkeypatch.setattr(
        _Growth,
        "_child_distance",
        lambda self, ex, cid, key=None: np.nan if cid == bad else real(self, ex, cid, key),
    )
    idx = np.arange(len(root.exemplars))
    for h in (1e-9, 1e9):  # passes on every finite distance, fails on them
        for ex in root.exemplars:
            ex.__dict__.pop("_near_cache", None)
        assert lib._separated(idx, None, h, _Rows(lib, root)) is False
        assert _full_separated(lib, idx, None, h, _Rows(lib, root)) is False


def test_a_merge_renumbers_the_primitives_an_exemplar_names_as_likely_nearest() -> None:
    lib = _grown(4, 12)
    assert lib.n_primitives >= 3
    keep, drop = lib.primitives[0], lib.primitives[1]
    above = lib.primitives[-1]
    ex = lib.nodes_[above].exemplars[0]  # a primitive the merge leaves alone
    ex._likely = ((drop, above, keep), above + 1)
    lib.merge(keep, drop)
    assert ex._likely == ((keep, above - 1, keep), above)  # drop is keep now, the ids above it one lower
    assert set(ex._likely[0]) <= set(lib.primitives)
