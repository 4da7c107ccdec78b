"""Benchmark the whole incremental learner: real-time factor and per-frame cost, compiled vs numpy.

The learner is timed as the main job drives it, ``observe`` then ``act`` per
frame, on pose features computed beforehand (the env's own cost is in
``scripts/bench_envs.py``). Each case runs once per backend in this process,
numpy (the reference loops) and numba (the compiled ones, warmed up first),
so ``speed_ratio`` = numpy time / numba time compares like with like.

Cases:
  paper    the synthetic paper protocol (104 s at 30 Hz)
  cmu      the three shared CMU trials streamed in turn (../shared/data/cmu)
  stream   a long synthetic Markov stream: cost per frame over minutes 1, 10, 30, 60
  library  a primitive library grown to 20, 50 and 200 primitives (one per
           distinct random movement, 7 repetitions each): the cost of
           recognising a segment and of a whole ``observe`` (recognise, encode,
           place in the tree, cluster; mean and median over 20), and of the
           per-frame label of the movement in progress (a frame, and building
           its network after the library changed), against the number of
           primitives
  compile  numba's first-use compile time (an empty cache) against a warm cache,
           each in a fresh interpreter

Usage:

    python scripts/bench_learner.py [--cases paper,cmu,stream,library,compile]
        [--minutes 60] [--sizes 20,50,200] [--backends numpy,numba] [--json PATH]
        [--set library.held_out=downdate]
"""

from __future__ import annotations

import argparse
import gc
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from agents import IncrementalHHMMLearner
from agents.commands.settings import SettingError, add_setting_option, fixed_settings
from envs.sources import load_source
from hhmm_gym import backend
from hhmm_gym.learner import LearnerConfig
from hhmm_gym.motion import pose_features
from hhmm_gym.primitives import PrimitiveLibrary
from hhmm_gym.primitives.online import OnlineRecognizer
from hhmm_gym.runs import write_results

RATE = 30.0
CMU = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cmu"


def rss_mb() -> float:
    """Resident memory of this process (MB), from /proc (0 where there is none)."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return 0.0
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


class GCTimer:
    """Seconds Python's garbage collector ran, and its full (generation 2) collections, in a block."""

    def __init__(self) -> None:
        self.seconds, self.full, self._t0 = 0.0, 0, 0.0

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.seconds += time.perf_counter() - self._t0
            self.full += info["generation"] == 2

    def __enter__(self) -> GCTimer:
        gc.callbacks.append(self._callback)
        return self

    def __exit__(self, *exc) -> None:
        gc.callbacks.remove(self._callback)


def stream(
    F: np.ndarray,
    labels: list,
    marks: list[int] | None = None,
    memory: dict | None = None,
    config: LearnerConfig | None = None,
    collector: GCTimer | None = None,
) -> tuple[float, dict[int, float]]:
    """Feed frames through a new learner (observe + act); total seconds and per-frame cost per mark.

    ``marks`` are minute numbers: the mean cost per frame over the frames of that minute;
    ``memory`` (if given) receives the resident memory (MB) at the end of each marked minute;
    ``collector`` (if given) the garbage collector's time over the stream.
    """
    lr = IncrementalHHMMLearner(config)
    per_min = int(60 * RATE)
    ends = {m * per_min - 1: m for m in marks or []}
    times = np.empty(len(F))
    with collector or GCTimer():
        t_start = time.perf_counter()
        for t in range(len(F)):
            t0 = time.perf_counter()
            lr.observe(F[t], labels[t])
            lr.act(F[t])
            times[t] = time.perf_counter() - t0
            if memory is not None and t in ends:
                memory[ends[t]] = rss_mb()
        lr.flush()
        total = time.perf_counter() - t_start
    costs = {}
    for m in marks or []:
        seg = times[(m - 1) * per_min : m * per_min]
        if len(seg):
            costs[m] = float(seg.mean())
    return total, costs


def motion_case(
    name: str, motion, backends: list[str], warm: bool, config: LearnerConfig | None = None
) -> dict:
    F = pose_features(motion).values
    labels = [motion.label_name(t) for t in range(motion.n_frames)]
    secs = motion.n_frames / RATE
    out: dict = {"frames": motion.n_frames, "seconds_of_motion": secs}
    for b in backends:
        with backend.use_backend(b):
            if warm:
                backend.warm_up()  # compile (or load the cache) outside the timing
            collector = GCTimer()
            total, _ = stream(F, labels, config=config, collector=collector)
        out[b] = {
            "wall_s": total,
            "realtime_factor": secs / total,
            "us_per_frame": 1e6 * total / len(F),
            "gc_s": collector.seconds,
            "gc_full_collections": collector.full,
        }
        print(
            f"  {name:6s} {b:6s} {total:7.2f} s  {secs / total:7.1f}x real time  "
            f"{1e6 * total / len(F):7.0f} us/frame  (garbage collection {collector.seconds:5.3f} s, "
            f"{collector.full} full)"
        )
    if len(backends) == 2:
        out["speed_ratio"] = out["numpy"]["wall_s"] / out["numba"]["wall_s"]
        print(f"  {name:6s} speed_ratio (numpy time / numba time) {out['speed_ratio']:.2f}")
    return out


def _spread(costs: dict[int, float]) -> float | None:
    """max / min - 1 of the per-frame costs (None for fewer than two)."""
    return max(costs.values()) / min(costs.values()) - 1 if len(costs) > 1 else None


def long_stream(minutes: int, backends: list[str], config: LearnerConfig | None = None) -> dict:
    n = int(np.ceil(minutes * 60 / 4.0 * 200 / 60)) + 50  # ~200 primitives per 4 minutes
    m = load_source("synthetic", "markov", seed=0, n_primitives=n)
    m = m.slice(0, min(m.n_frames, int(minutes * 60 * RATE)))
    F = pose_features(m).values
    labels = [m.label_name(t) for t in range(m.n_frames)]
    marks = sorted({1, 10, 30, 60, minutes} & set(range(1, minutes + 1)))
    out: dict = {"minutes": m.n_frames / RATE / 60, "marks": marks}
    for b in backends:
        memory: dict[int, float] = {}
        collector = GCTimer()
        with backend.use_backend(b):
            backend.warm_up()  # compile (or load the cache) outside the timing
            total, costs = stream(F, labels, marks, memory, config, collector)
        flat = _spread(costs)
        out[b] = {
            "wall_s": total,
            "realtime_factor": m.n_frames / RATE / total,
            "gc_s": collector.seconds,
            "gc_full_collections": collector.full,
            "us_per_frame_at_minute": {str(k): 1e6 * v for k, v in costs.items()},
            "rss_mb_at_minute": {str(k): v for k, v in memory.items()},
            "max_over_min": flat,
            # once the library holds every primitive (about minute 10 here) the cost should stay flat
            "spread_from_minute_10": _spread({k: v for k, v in costs.items() if k >= 10}),
        }
        cells = "  ".join(f"min {k}: {1e6 * v:5.0f} us {memory.get(k, 0):4.0f} MB" for k, v in costs.items())
        print(
            f"  stream {b:6s} {total:7.1f} s  {m.n_frames / RATE / total:6.1f}x  {cells}  "
            f"(garbage collection {collector.seconds:.2f} s, {collector.full} full)"
        )
    return out


def _movement(rng: np.random.Generator, K: int) -> tuple[np.ndarray, ...]:
    return rng.normal(size=K) * 0.8, rng.normal(size=K) * 0.8, rng.normal(size=K) * 0.5


def _repetition(mv: tuple[np.ndarray, ...], rng: np.random.Generator) -> np.ndarray:
    """A minimum-jerk reach from a to b with a bump c, 35-45 frames, 3 cm noise."""
    a, b, c = mv
    T = int(rng.integers(35, 46))
    s = np.linspace(0, 1, T)[:, None]
    return (
        a + (b - a) * (3 * s**2 - 2 * s**3) + c * np.sin(np.pi * s) + rng.normal(scale=0.03, size=(T, len(a)))
    )


def library_case(sizes: list[int], backends: list[str], K: int = 62, reps: int = 7) -> dict:
    rng = np.random.default_rng(0)
    lib = PrimitiveLibrary(rate=RATE)
    movements = []
    out: dict = {"n_features": K, "repetitions": reps, "sizes": {}}
    probe_rng = np.random.default_rng(1)
    for size in sorted(sizes):
        while len(movements) < size:
            mv = _movement(rng, K)
            movements.append(mv)
            for _ in range(reps):
                lib.observe(_repetition(mv, rng), label=f"m{len(movements) - 1}")
        probes = [
            _repetition(movements[int(probe_rng.integers(len(movements)))], probe_rng) for _ in range(20)
        ]
        row: dict = {"n_primitives": lib.n_primitives}
        for b in backends:
            with backend.use_backend(b):
                lib._bank = None
                lib.recognise(probes[0])  # build the bank (and compile) outside the timing
                t0 = time.perf_counter()
                hits = sum(lib.recognise(p).primitive is not None for p in probes)
                rec = (time.perf_counter() - t0) / len(probes)
                # a whole observe of 20 new repetitions of known movements (this grows the library's
                # nodes; a few of them retrain a primitive, so the mean is over enough to include those)
                obs = []
                for _ in range(20):
                    x = _repetition(movements[int(probe_rng.integers(len(movements)))], probe_rng)
                    t0 = time.perf_counter()
                    lib.observe(x)
                    obs.append(time.perf_counter() - t0)
                # the per-frame labels (learner.online) on the probes' frames, once their network is built
                frames = np.concatenate(probes)
                online = OnlineRecognizer()
                online.step(lib, frames[0])
                t0 = time.perf_counter()
                for f in frames[1:]:
                    online.step(lib, f)
                per_frame = (time.perf_counter() - t0) / (len(frames) - 1)
                t0 = time.perf_counter()
                online._net = None
                online.step(lib, frames[0])
                rebuild = time.perf_counter() - t0
            row[b] = {
                "recognise_ms": 1e3 * rec,
                "observe_ms": 1e3 * float(np.mean(obs)),
                "observe_median_ms": 1e3 * float(np.median(obs)),
                "recognised": hits,
                "online_step_us": 1e6 * per_frame,
                "online_rebuild_ms": 1e3 * rebuild,
            }
            print(
                f"  library M={lib.n_primitives:4d} {b:6s} recognise {1e3 * rec:7.2f} ms  "
                f"observe {1e3 * np.mean(obs):7.2f} ms (median {1e3 * np.median(obs):6.2f})  "
                f"({hits}/{len(probes)} recognised)  per-frame label {1e6 * per_frame:6.1f} us "
                f"(network built in {1e3 * rebuild:5.2f} ms)"
            )
        out["sizes"][str(size)] = row
    small, large = str(min(sizes)), str(max(sizes))
    for b in backends:
        out[f"{b}_recognise_growth"] = (
            out["sizes"][large][b]["recognise_ms"] / out["sizes"][small][b]["recognise_ms"]
        )
        out[f"{b}_observe_growth"] = (
            out["sizes"][large][b]["observe_ms"] / out["sizes"][small][b]["observe_ms"]
        )
        print(
            f"  library {b}: {large} vs {small} primitives: recognise x{out[f'{b}_recognise_growth']:.2f}, "
            f"observe x{out[f'{b}_observe_growth']:.2f}"
        )
    return out


_COMPILE_PROBE = """
import time
t0 = time.perf_counter()
from hhmm_gym import backend
t1 = time.perf_counter()
print(t1 - t0, backend.warm_up())
"""


def compile_case() -> dict:
    """Seconds to compile every kernel in a fresh interpreter with an empty numba cache, then cached."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "HHMM_GYM_BACKEND": "numba"}
        runs = []
        for _ in range(2):  # the first fills the empty cache, the second reads it
            res = subprocess.run(
                [sys.executable, "-c", _COMPILE_PROBE], env=env, capture_output=True, text=True
            )
            if res.returncode:
                raise RuntimeError(res.stderr)
            runs.append([float(v) for v in res.stdout.split()[-2:]])
    out = {"import_s": runs[1][0], "compile_s": runs[0][1], "cached_s": runs[1][1]}
    print(
        f"  compile: every kernel compiled in {out['compile_s']:.2f} s on first use, "
        f"loaded from the cache in {out['cached_s']:.2f} s"
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--cases", default="paper,cmu,stream,library,compile", help="comma-separated cases to run"
    )
    ap.add_argument("--minutes", type=int, default=60, help="length of the long stream (minutes)")
    ap.add_argument("--sizes", default="20,50,200", help="library sizes (primitives)")
    ap.add_argument("--backends", default="numpy,numba", help="backends to time, in this order")
    ap.add_argument("--stream-backends", default="numpy,numba", help="backends for the long stream")
    ap.add_argument("--data", type=Path, default=CMU, help="folder with the CMU AMC files and labels/")
    ap.add_argument("--json", type=Path, help="write the figures to this JSON file")
    add_setting_option(
        ap,
        "SECTION.FIELD=VALUE",
        "a learner setting for the paper, cmu and stream cases, e.g. --set library.held_out=downdate",
    )
    args = ap.parse_args()
    try:
        config = fixed_settings(args.set)
    except SettingError as exc:
        ap.error(str(exc))
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    for b in backends + args.stream_backends.split(","):
        if b not in backend.BACKENDS:
            ap.error(f"unknown backend {b!r}; choose from {', '.join(backend.BACKENDS)}")
    if args.minutes < 1:
        ap.error("--minutes must be >= 1")
    results: dict = {"machine": {"cpus": os.cpu_count()}, "backends": backends}
    if args.set:
        results["settings"] = list(args.set)
    if "paper" in cases:
        results["paper"] = motion_case(
            "paper", load_source("synthetic", "paper", seed=0), backends, warm=True, config=config
        )
    if "cmu" in cases:
        files = sorted(args.data.glob("*.amc"))
        if not files:
            ap.error(f"no AMC files in {args.data}")
        results["cmu"] = motion_case("cmu", load_source("amc", files=files), backends, True, config)
        results["cmu"]["files"] = [f.name for f in files]
    if "stream" in cases:
        results["stream"] = long_stream(args.minutes, args.stream_backends.split(","), config)
    if "library" in cases:
        results["library"] = library_case([int(s) for s in args.sizes.split(",")], backends)
    if "compile" in cases:
        results["compile"] = compile_case()
    if args.json:
        print(f"wrote {write_results(args.json, results, 2)}")


if __name__ == "__main__":
    main()
