"""The main job, ``hhmm-gym learn``: a demonstrator through DemoStream-v0 into the learner, and a report."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from envs import DemoStreamEnv
from hhmm_gym import backend
from hhmm_gym.errors import BadFrameError
from hhmm_gym.learner import IncrementalHHMMLearner, LearnerConfig
from hhmm_gym.motion import pose_features
from hhmm_gym.motion.ik import IKConfig, MarkerIK
from hhmm_gym.motion.markers import MAX_NOISE_MM
from hhmm_gym.primitives import LibraryConfig
from hhmm_gym.runs import RunFolder, dumps_json, output_header

from .learn_report import learn_report, print_report, write_report_files
from .learn_resume import _Interrupt, resume_extra, source_fingerprint
from .options import JobError, check_seed, command_settings, existing_file
from .settings import add_setting_option, fixed_settings

log = logging.getLogger("hhmm_gym")
CHECKPOINT = "learner.npz"
# The default checkpoint interval, in seconds of the wall clock (--checkpoint-every: of motion).
WALL_CHECKPOINT = 30.0


NAME = "learn"
HELP = "learn primitives and their sequencing online from a demonstrator (the main job)"
DESCRIPTION = (
    "Streams a demonstrator through the DemoStream-v0 environment into the incremental HHMM "
    "learner (online segmenter -> primitive library -> partial sequences -> upper HMM), "
    "frame by frame, predicting the next pose as it goes. With no arguments: the synthetic "
    "demonstrator performing the paper's protocol. Prints the primitives, the upper "
    "transition table after each incremental training sequence (NT = not trained), the "
    "offline Baum-Welch table, and, where labels exist, many-to-one frame accuracy, the "
    "Hungarian-aligned Hamming distance (beside k-means on the same frames) and the "
    "prediction error against copying the current frame. Writes to the run folder: "
    "learner.npz (the whole learner, checkpointed while streaming; --resume goes on from "
    "it), report.json, assignments.csv (one row per frame), table_*.png, segmentation.png, "
    "tree.png and one MP4 per learned primitive. Ctrl-C (SIGINT) or SIGTERM finishes the frame, "
    "writes the checkpoint and prints the --resume command; a folder that holds another run "
    "is refused (--overwrite replaces it), and one in use by a live run too."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``hhmm-gym learn``."""
    p.add_argument(
        "--source",
        choices=["synthetic", "amc", "c3d"],
        default="synthetic",
        help="synthetic demonstrator (default), CMU AMC files, or a C3D marker file (implies --markers)",
    )
    p.add_argument(
        "files",
        nargs="*",
        help="AMC files for --source amc (labels from labels/NAME.txt beside them), "
        "one C3D file for --source c3d",
    )
    p.add_argument(
        "--markers",
        action="store_true",
        help="watch markers instead of joint angles: the demonstrator's motion becomes the 41 markers of "
        "the virtual full-body set, and online inverse kinematics turns each frame back into joint angles "
        "before the learner sees it (the front end of the paper's Fig. 1)",
    )
    p.add_argument(
        "--marker-noise", type=float, default=0.0, metavar="MM", help="sensor noise per coordinate (mm)"
    )
    p.add_argument(
        "--marker-dropout",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="fraction of marker-frames missing, in spans of about 0.25 s",
    )
    p.add_argument(
        "--marker-swaps", type=int, default=0, metavar="N", help="label swaps between nearby markers"
    )
    p.add_argument(
        "--markov",
        type=int,
        metavar="N",
        help="a Markov-chain script of N primitives instead of the paper's protocol (synthetic source)",
    )
    p.add_argument("--seed", type=int, default=0, help="demonstrator seed")
    p.add_argument(
        "--min-exemplars",
        type=int,
        default=LibraryConfig().min_exemplars,
        help="similar segments that form a primitive",
    )
    p.add_argument(
        "--checkpoint-every",
        type=float,
        default=None,
        metavar="SECONDS",
        help="save the learner every so many seconds of motion (0: only at the end); by default, or "
        f"as the resumed run did, every {WALL_CHECKPOINT:g} s of the wall clock (a live stream: every "
        f"{WALL_CHECKPOINT:g} s of motion; a recording replayed at 100x: seldom)",
    )
    p.add_argument(
        "--skip-bad-frames",
        action="store_true",
        help="drop frames with implausible values (an AMC angle beyond 1080 degrees, a feature beyond "
        "+-100) and count them, instead of stopping at the first",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace what a non-empty --out folder holds (default: refuse)",
    )
    p.add_argument(
        "--resume",
        metavar="DIR",
        help="go on from the checkpoint in a run folder (with its own "
        "source and settings; --min-exemplars is ignored)",
    )
    p.add_argument(
        "--stop-at", type=float, metavar="SECONDS", help="stop after this much motion (for testing)"
    )
    add_setting_option(
        p,
        "SECTION.FIELD=VALUE",
        "a learner setting, e.g. --set library.model=fhmm or --set segmenter.window=0.5 "
        "(LibraryConfig and SegmenterConfig fields; repeatable; ignored with --resume)",
    )
    p.add_argument("--no-video", action="store_true", help="skip the primitive MP4s")
    p.add_argument("--out", help="run folder (default runs/learn-<time>, or the --resume folder)")


MAX_MARKOV = 5000  # primitives in a --markov script
MAX_SWAPS = 10000  # --marker-swaps


def learner_settings(args: argparse.Namespace) -> LearnerConfig:
    """The learner's settings: ``--min-exemplars``, then every ``--set SECTION.FIELD=VALUE``."""
    return fixed_settings(args.set, {"library.min_exemplars": args.min_exemplars})


def _source_args(args: argparse.Namespace) -> dict:
    src = _motion_source_args(args)
    if args.markers or args.source == "c3d":
        src["observation"] = "markers"
        if args.source != "c3d":
            src.update(
                marker_noise=float(args.marker_noise),
                marker_dropout=float(args.marker_dropout),
                marker_swaps=int(args.marker_swaps),
                marker_seed=int(args.seed),
            )
    return src


def _motion_source_args(args: argparse.Namespace) -> dict:
    if args.source == "c3d":
        if len(args.files) != 1:
            raise JobError("--source c3d reads one C3D file")
        existing_file(args.files[0], "C3D file")
        return {"source": "c3d", "files": [str(Path(args.files[0]).resolve())]}
    if args.source == "amc":
        if not args.files:
            raise JobError("--source amc needs one or more AMC files")
        for f in args.files:
            existing_file(f, "AMC file")
        src = {"source": "amc", "files": [str(Path(f).resolve()) for f in args.files]}
        if args.skip_bad_frames:
            src["bad_frames"] = "skip"
        return src
    if args.files:
        raise JobError("files are only read with --source amc")
    if args.markov is not None:
        return {
            "source": "synthetic",
            "script": "markov",
            "n_primitives": int(args.markov),
            "seed": args.seed,
        }
    return {"source": "synthetic", "script": "paper", "seed": args.seed}


def _check_options(args: argparse.Namespace) -> None:
    """Every numeric option in range, before anything is created."""
    if args.markov is not None and not 1 <= args.markov <= MAX_MARKOV:
        raise JobError(
            f"--markov must be in [1, {MAX_MARKOV}] primitives (about 100 minutes of motion; the script is "
            f"made before the stream starts), got {args.markov}"
        )
    check_seed("--seed", args.seed)
    if not (math.isfinite(args.marker_noise) and 0 <= args.marker_noise <= MAX_NOISE_MM):
        raise JobError(
            f"--marker-noise must be a number of mm in [0, {MAX_NOISE_MM:g}], got {args.marker_noise}"
        )
    if not 0 <= args.marker_dropout < 1:
        raise JobError(f"--marker-dropout must be in [0, 1), got {args.marker_dropout}")
    if not 0 <= args.marker_swaps <= MAX_SWAPS:
        raise JobError(
            f"--marker-swaps must be in [0, {MAX_SWAPS}] (label swaps in the stream), got {args.marker_swaps}"
        )
    faults = args.marker_noise or args.marker_dropout or args.marker_swaps
    if faults and not args.markers and args.source != "c3d":
        raise JobError("--marker-noise, --marker-dropout and --marker-swaps need --markers")
    if faults and args.source == "c3d":
        raise JobError(
            "a C3D file has its own noise and gaps: --marker-* faults apply to computed markers only"
        )
    if args.min_exemplars < 2:
        raise JobError(
            f"--min-exemplars must be >= 2 (segments in common form a primitive), got {args.min_exemplars}"
        )
    every = args.checkpoint_every
    if every is not None and not (math.isfinite(every) and every >= 0):
        raise JobError(f"--checkpoint-every must be a finite number of seconds >= 0, got {every}")
    if args.stop_at is not None and not (math.isfinite(args.stop_at) and args.stop_at > 0):
        raise JobError(f"--stop-at must be a finite number of seconds > 0, got {args.stop_at}")


@dataclass(frozen=True)
class StreamJob:
    """One ``hhmm-gym learn`` run, read from the command line once (:meth:`from_args`).

    Parameters
    ----------
    source : dict
        The ``DemoStreamEnv`` arguments of the demonstrator (what the checkpoint records).
    fingerprint : dict
        The source files' sizes and hashes, refused on resume when they changed.
    start : int
        The source frame the stream starts at (0, or a resumed checkpoint's).
    stop : float or None
        Seconds of motion after which to stop (``--stop-at``).
    checkpoint_every : float or None
        Seconds of motion between checkpoints (0: only at the end); None, every
        :data:`WALL_CHECKPOINT` seconds of the wall clock (the default).
    skip_bad_frames : bool
        Drop frames the learner refuses instead of stopping.
    seed : int
        The env's reset seed.
    video : bool
        Write the primitive MP4s.
    command : dict
        The command's options as the report records them.
    """

    source: dict
    fingerprint: dict
    start: int
    stop: float | None
    checkpoint_every: float | None
    skip_bad_frames: bool
    seed: int
    video: bool
    command: dict

    def extra(self, frame: int, skipped: list[int]) -> dict:
        """What a checkpoint at source frame ``frame`` records beside the learner, for ``--resume``."""
        return {
            "source_args": self.source,
            "fingerprint": self.fingerprint,
            "checkpoint_every": self.checkpoint_every,
            "skip_bad_frames": self.skip_bad_frames,
            "source_frame": frame,
            "skipped_frames": list(skipped),
        }


def _resume(args: argparse.Namespace) -> tuple[IncrementalHHMMLearner, StreamJob, list[int], bool]:
    """The learner, job, skipped frames and same-folder flag of ``--resume DIR``."""
    ckpt = Path(args.resume) / CHECKPOINT
    if not ckpt.is_file():
        raise JobError(f"--resume {args.resume}: no {CHECKPOINT} there to resume")
    learner = IncrementalHHMMLearner.load(ckpt)
    extra = resume_extra(ckpt, IncrementalHHMMLearner.read_extra(ckpt))
    src = extra["source_args"]
    fingerprint = source_fingerprint(src)
    if "fingerprint" in extra and fingerprint != extra["fingerprint"]:
        raise JobError(
            f"the source of {ckpt} changed since the checkpoint (a file was replaced, edited or "
            "truncated); resuming would mix two recordings: start a new run instead"
        )
    every_s = (
        args.checkpoint_every if args.checkpoint_every is not None else extra.get("checkpoint_every", 30.0)
    )  # a checkpoint from before the wall-clock default says 30.0 (seconds of motion)
    skip = bool(extra.get("skip_bad_frames", False)) or args.skip_bad_frames
    skipped = [int(f) for f in extra.get("skipped_frames", [])]
    if skip and "source_frame" not in extra:
        raise JobError(
            f"{ckpt} skipped frames but does not say where in the source it stopped; start a new run"
        )
    start = int(extra.get("source_frame", learner.n_frames))
    if start - len(skipped) != learner.n_frames:
        raise JobError(f"{ckpt}: its source position and frame count disagree; start a new run instead")
    same = args.out is None or Path(args.out).resolve() == Path(args.resume).resolve()
    print(f"resuming {ckpt} at frame {learner.n_frames} ({src})")
    return learner, _job(args, src, fingerprint, start, every_s, skip), skipped, same


def _job(
    args: argparse.Namespace, src: dict, fingerprint: dict, start: int, every_s: float | None, skip: bool
) -> StreamJob:
    return StreamJob(
        source=src,
        fingerprint=fingerprint,
        start=start,
        stop=args.stop_at,
        checkpoint_every=every_s,
        skip_bad_frames=skip,
        seed=args.seed,
        video=not args.no_video,
        command=command_settings(args),
    )


def run(args: argparse.Namespace) -> int:
    if not getattr(args, "verbose", False):  # the progress bar and its event lines say it all
        log.setLevel(logging.WARNING)
    _check_options(args)
    if args.resume:
        learner, job, skipped, same = _resume(args)
    else:
        src = _source_args(args)
        learner = IncrementalHHMMLearner(learner_settings(args))
        job = _job(args, src, source_fingerprint(src), 0, args.checkpoint_every, args.skip_bad_frames)
        skipped, same = [], False  # skipped: source frames dropped by --skip-bad-frames
    env = DemoStreamEnv(
        **job.source
    )  # the source is read before the folder is touched (--overwrite included)
    if job.start > env.motion.n_frames:
        raise JobError(
            f"the checkpoint is at frame {job.start}, but the source has only {env.motion.n_frames} frames"
        )
    # resuming into the same folder keeps it; into another one, that folder starts a run of its own
    with RunFolder(
        args.out or args.resume,
        "learn",
        resume=same,
        overwrite=args.overwrite,
        options=("--resume", "--overwrite"),
    ) as folder:
        return _stream(job, learner, env, folder.path, skipped)


def _event_lines(learner: IncrementalHHMMLearner, events: list, seconds: float) -> None:
    """One progress line per primitive formed or merged and per upper-HMM update."""
    name = learner.library.name
    for ev in events:
        if ev.kind == "formed":
            tqdm.write(f"  {seconds:7.1f} s  primitive {name(ev.primitive)} formed")
        elif ev.kind == "merged":
            tqdm.write(
                f"  {seconds:7.1f} s  two primitives were one movement: merged into {name(ev.primitive)}"
            )
        elif ev.kind == "update":
            names = " ".join(name(i).split(":")[-1] for i in ev.sequence)
            tqdm.write(f"  {seconds:7.1f} s  upper HMM trained on a sequence of {len(ev.sequence)}: {names}")


def _stream(
    job: StreamJob, learner: IncrementalHHMMLearner, env: DemoStreamEnv, out: Path, skipped: list[int]
) -> int:
    """Stream ``env``'s motion from ``job.start`` into ``learner``, checkpointing into ``out``; report.

    ``skipped`` (source frames dropped so far) grows with each frame skipped.
    """
    rate = env.rate
    if learner.finished:
        print("the checkpoint is of a finished stream; reporting it")
    # markers in: online IK turns each frame into pose features (a resumed run starts it cold)
    # the IK's smoothness prior expects the stream's own noise (never less than a calibrated system's)
    ik = IKConfig(noise_mm=max(IKConfig().noise_mm, env.marker_noise))
    front = MarkerIK(config=ik) if env.observation == "markers" else None
    total = env.motion.n_frames
    compile_s = backend.warm_up()
    if compile_s > 5.0:  # a guess from the time: a cache load takes 0.3-1 s here, a first compile 20-35 s
        print(
            f"compiled the numba kernels in {compile_s:.1f} s (first run on this machine; cached from now on)"
        )
    t0 = time.perf_counter()
    every = int(round(job.checkpoint_every * rate)) if job.checkpoint_every else 0
    wall_every = WALL_CHECKPOINT if job.checkpoint_every is None else 0.0
    stop = total if job.stop is None else min(total, int(round(job.stop * rate)))
    start, n_before = job.start, len(skipped)
    frame = start

    last_save = t0

    def save() -> None:
        nonlocal last_save
        learner.save(out / CHECKPOINT, extra=job.extra(frame, skipped))
        last_save = time.perf_counter()

    def observe(obs, label) -> list | None:
        """The learner's events for this frame, or None for a frame refused and skipped."""
        try:
            return learner.observe(obs, label)
        except BadFrameError as exc:
            if not job.skip_bad_frames:
                save()
                raise JobError(
                    f"{exc}\nthe learner is saved as it was before this frame; drop such frames with "
                    f"--skip-bad-frames (hhmm-gym learn --resume {out} --skip-bad-frames)"
                ) from None
            skipped.append(frame)
            learner.drop_prediction()  # it was for the frame just skipped: score nothing against it
            return None

    with _Interrupt() as interrupt:
        if not learner.finished and start < stop and start >= env.n_steps:
            # only frames with no prediction target are left (the env cannot start there): feed them
            F = pose_features(env.motion).values
            for t in range(start, stop):
                frame = t
                f = F[t] if front is None else front.features(env._markers[t])
                observe(f, env.motion.label_name(t))
            frame = stop
        elif not learner.finished and start < stop and interrupt.signum is None:
            obs, info = env.reset(seed=job.seed, options={"start": start})
            bar = tqdm(total=stop, initial=start, unit="frame", desc="learning", dynamic_ncols=True)
            lo, hi = env.action_space.low, env.action_space.high
            now = (None, "-")  # the movement in progress: its primitive and name, for the bar
            while True:
                feat = front.features(obs) if front is not None else obs
                events = observe(feat, info.get("label"))
                _event_lines(learner, events or [], frame / rate)
                frame += 1
                bar.update(1)
                if learner.online.label != now[0] or events:  # a name changes only with the library
                    pid = learner.online.label
                    now = (pid, learner.library.name(pid) if pid >= 0 else "-")
                bar.set_postfix(
                    now=now[1], primitives=learner.library.n_primitives, sequences=len(learner.tables),
                    refresh=False,
                )  # fmt: skip
                if frame >= total:
                    break
                # before any save: the checkpoint holds this prediction (none for a skipped frame)
                action = learner.act(feat) if events is not None else np.nan_to_num(np.asarray(feat, float))
                if interrupt.signum is not None:
                    break
                if (every and frame % every == 0) or (
                    wall_every and time.perf_counter() - last_save >= wall_every
                ):
                    save()
                if frame >= stop:
                    break
                obs, _, _, truncated, info = env.step(np.clip(action, lo, hi))
                if truncated and frame == total - 1:
                    continue  # the last frame is observed above on the next pass
            bar.close()
        if frame >= total and not learner.finished and interrupt.signum is None:
            learner.flush()  # also when a resume finds the whole source already observed
        wall = time.perf_counter() - t0
        save()
    if interrupt.signum is not None:
        name = signal.Signals(interrupt.signum).name
        print(
            f"\n{name}: stopped at frame {learner.n_frames} ({learner.n_frames / rate:.1f} s of motion); "
            f"the learner is saved in {out / CHECKPOINT}\nresume with: hhmm-gym learn --resume {out}"
        )
        return 128 + interrupt.signum
    if len(skipped) > n_before:
        print(f"skipped {len(skipped) - n_before} bad frames (--skip-bad-frames)")
    index = np.delete(np.arange(total), skipped)[: learner.n_frames]  # learner frame -> source frame
    # pose observations are the source's pose features: the final labels re-recognise every segment
    # from them (the learner keeps the frames of its newest max_history segments only)
    report = learn_report(
        learner, env.motion, env.rate, wall, learner.n_frames - (start - n_before), index, front is None
    )
    print_report(report)
    write_report_files(learner, env.motion, report, out, video=job.video, index=index)
    report["skipped_frames"] = len(skipped)
    settings = {"command": job.command, "source": job.source, "learner": learner.config.to_dict()}
    report = {**output_header("hhmm-gym/learn-report", 1, settings), **report}
    (out / "report.json").write_text(dumps_json(report, indent=2))
    print(f"\nwrote {out}/ (learner.npz, report.json, assignments.csv, PNGs{', MP4s' if job.video else ''})")
    return 0
