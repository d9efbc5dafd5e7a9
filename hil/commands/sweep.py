"""``hil sweep``: the paper's sensitivity studies, sweeps of any parameter and Monte Carlo draws,
of any size: run in chunks (here on every core, or on a Dask cluster), rows streamed to a file
as chunks complete, memory bounded whatever the number of variants."""

from __future__ import annotations

import argparse
import copy
import math
import os
import sys
import threading
import types
from collections.abc import Callable
from typing import Any, NoReturn

import numpy as np
import yaml

from .. import outputs
from ..batch import COLUMNS, MEASURE_COLUMNS, param_matrix
from ..config import ConfigError, get_dotted, leaf_keys, public, validate
from ..core.sampling import draws, parse_dist
from ..core.summary import EXACT_LIMIT, Summary
from ..errors import UsageError
from ..rowfile import RowWriter, at_rest, check_out, json_row
from ..rt.signals import signal_name, stop_on_signals
from ..simulate import BATCHABLE, kernel_refusal, refuse_drivetrain, structure_groups
from ..sweep_run import BLOCK, CHUNK, ChunkId, Outcome, Sweep, human_duration, run_chunk
from ..texttable import table
from .common import add_config_arguments, chosen_parameters, emit_json, info, load_config
from .progress import ProgressETA

# The paper's studies (SPEC.md section 7): the model wrong, the truth fixed.
STUDIES: dict[str, dict[str, Any]] = {
    "mass-inertia": {"vary": "robot.mass,robot.inertia", "scale": "0.2:2.0:19"},
    "cm-offset": {"vary": "robot.cm_offset", "values": "-0.05:0.15:21"},
}
# How --vary's keys vary: (option, metavar, help).
VARIANTS = (
    ("--scale", "FROM:TO:N", "multiply the keys' configured values by N factors from FROM to "
                             "TO (a negative FROM: --scale=-1:1:3)"),
    ("--values", "FROM:TO:N", "set the keys to N values from FROM to TO"),
    ("--list", "V1,V2,...", "set the keys to each of these values (numbers or words, e.g. "
                            "euler,rk4)"),
)
DEFAULT_SAMPLES = 1000
MAX_TIME = 600.0  # [s] a sweep estimated to take longer is refused unless --max-time allows it
MEMORY_BOUND = 1 << 30  # [bytes] what a sweep may hold
KEEP_BYTES = 2500  # per row kept for --json (a nested dict and its text)
STRUCTURAL_LIMIT = 10_000  # variants of a sweep whose keys change the run's structure
SERIES = 2000  # rows kept for the table and the plot of a long sweep (evenly spaced)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p, path=False)
    p.add_argument(
        "--study",
        choices=sorted(STUDIES),
        default=None,
        help="one of the paper's studies (default: mass-inertia unless --vary or --sample)",
    )
    p.add_argument(
        "--vary",
        metavar="KEY[,KEY...]",
        help="configuration keys to vary together, e.g. robot.mass,robot.inertia",
    )
    how = p.add_mutually_exclusive_group()  # the values --vary's keys take
    for option, metavar, text in VARIANTS:
        how.add_argument(option, metavar=metavar, help=text)
    p.add_argument(
        "--sample",
        action="append",
        default=[],
        metavar="KEY=DIST",
        help="Monte Carlo: draw KEY from normal(MEAN,SD), uniform(LO,HI) or lognormal(MU,SIGMA) "
        "(repeatable, one distribution per key)",
    )
    p.add_argument(
        "--samples",
        type=int,
        metavar="N",
        default=None,
        help=f"variants drawn with --sample (default {DEFAULT_SAMPLES})",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the --sample draws (default 0)")
    p.add_argument(
        "--within",
        action="append",
        default=[],
        metavar="KEY=TOL",
        help="report the fraction of variants whose measure KEY (e.g. plan.norm.epae) is at most "
        "TOL (repeatable)",
    )
    p.add_argument(
        "--out",
        metavar="FILE",
        help="stream every row to FILE as chunks complete: JSON lines (.jsonl) or CSV (.csv)",
    )
    p.add_argument("--force", action="store_true", help="replace an --out or --plot file")
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        help="sweeps: RMSE and EPAE of x, y and the norm against the sweep; --sample: "
        "histograms of the measures",
    )
    p.add_argument(
        "--quiet", action="store_true", help="no progress bar and no tables (one-line summary)"
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        default=None,
        help="threads running the compiled kernel (default: every core)",
    )
    p.add_argument(
        "--engine",
        choices=("auto", "kernel", "numpy"),
        default="auto",
        help="the compiled kernel, the numpy batch, or auto: the kernel where it covers the "
        "configuration and numba is installed (default)",
    )
    p.add_argument(
        "--dask",
        metavar="ADDRESS|local",
        help="run the chunks on a Dask cluster (its scheduler's address, e.g. "
        "tcp://127.0.0.1:8786), or 'local': a LocalCluster of this machine's cores",
    )
    p.add_argument(
        "--max-time",
        type=float,
        metavar="SECONDS",
        default=MAX_TIME,
        help=f"refuse a sweep estimated to take longer (default {MAX_TIME:g})",
    )
    # argparse reads "--scale -1:1:3" as an option: say how to give it.
    p.error = types.MethodType(_error, p)  # type: ignore[method-assign]


def _error(self: argparse.ArgumentParser, message: str) -> NoReturn:
    for option in ("--scale", "--values"):
        if message == f"argument {option}: expected one argument":
            argv = sys.argv[1:]
            given = next((argv[i + 1] for i, a in enumerate(argv[:-1]) if a == option), None)
            if given and given.startswith("-"):
                message = (f"{option} {given}: a range that starts with a minus sign must be "
                           f"joined to the option: {option}={given}")
    print(f"{self.prog}: error: {message}", file=sys.stderr)
    sys.exit(2)


def parse_range(text: str, option: str) -> tuple[float, float, int]:
    parts = text.split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise UsageError(f"{option} {text}: expected FROM:TO:N, e.g. 0.2:2.0:19") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise UsageError(f"{option} {text}: FROM and TO must be finite numbers")
    if n < 1:
        raise UsageError(f"{option} {text}: N must be at least 1")
    return lo, hi, n


def parse_list(text: str) -> list[Any]:
    values = [yaml.safe_load(v) for v in text.split(",") if v.strip()]
    if not values:
        raise UsageError(f"--list {text}: expected comma-separated values, e.g. euler,rk4")
    return values


def check_key(key: str, option: str) -> None:
    """A configuration key the user named, or one line saying it is unknown (and what is near)."""
    known = leaf_keys()
    if key in known:
        return
    last = key.split(".")[-1]
    close = [k for k in known if k.split(".")[-1] == last or k.startswith(key + ".")]
    hint = f" (did you mean {', '.join(close[:6])}?)" if close else ""
    raise UsageError(f"{option} {key}: unknown configuration key{hint}")


def variants(
    base: dict[str, Any], keys: list[str], values: list[Any], scale: bool
) -> list[dict[str, Any]]:
    """One validated configuration per value: the keys set to it (or scaled by it)."""
    out = []
    for i, value in enumerate(values):
        cfg = copy.deepcopy(base)
        for key in keys:
            node = cfg
            *parents, leaf = key.split(".")
            for part in parents:
                node = node[part]
            if scale and (isinstance(node[leaf], bool) or not isinstance(node[leaf], int | float)):
                raise UsageError(f"--scale: {key} is not a number ({node[leaf]!r}); use --list")
            node[leaf] = node[leaf] * value if scale else value
        try:
            validate(cfg, f"sweep variant {i} ({', '.join(keys)} {'x' if scale else '='} {value})")
        except ConfigError as e:
            raise UsageError(str(e)) from None
        out.append(cfg)
    return out


def _with(base: dict[str, Any], keys: list[str], values: list[Any]) -> dict[str, Any]:
    cfg = copy.deepcopy(base)
    for key, value in zip(keys, values):
        node = cfg
        *parents, leaf = key.split(".")
        for part in parents:
            node = node[part]
        node[leaf] = value
    return cfg


def _validate_extremes(base: dict[str, Any], keys: list[str], columns: np.ndarray,
                       label: str) -> None:
    """Each key at its smallest and its largest value (the others as configured): the bounds
    of every key are intervals, so the variants between pass when these do."""
    for j, key in enumerate(keys):
        for fn, what in ((np.argmin, "smallest"), (np.argmax, "largest")):
            i = int(fn(columns[:, j]))
            value = float(columns[i, j])
            try:
                validate(_with(base, [key], [value]), f"{label} ({what} {key} = {value:g})")
            except ConfigError as e:
                raise UsageError(str(e)) from None


def parse_within(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip().removeprefix("measures.")
        if not sep:
            raise UsageError(f"--within {item}: expected KEY=TOL, e.g. plan.norm.epae=0.02")
        if key not in MEASURE_COLUMNS and key != "peak_command":
            raise UsageError(f"--within {item}: unknown measure {key} (measures: plan|run . "
                             "x|y|norm . rmse|mae|epae, or peak_command)")
        try:
            tol = float(raw)
        except ValueError:
            raise UsageError(f"--within {item}: TOL must be a number, got {raw!r}") from None
        if not (math.isfinite(tol) and tol >= 0):
            raise UsageError(f"--within {item}: TOL must be a finite number >= 0")
        out[key] = tol
    return out


def build_sweep(args: argparse.Namespace, base: dict[str, Any]) -> tuple[Sweep, str]:
    """The sweep the arguments ask for, its variants checked, and a line describing it."""
    if args.sample:
        if args.vary or args.study or args.scale or args.values or args.list:
            raise UsageError("--sample draws the variants: it excludes --study, --vary, --scale, "
                             "--values and --list")
        n = DEFAULT_SAMPLES if args.samples is None else args.samples
        if n < 1:
            raise UsageError(f"--samples {n}: must be at least 1")
        keys, dists = [], []
        for item in args.sample:
            key, sep, text = item.partition("=")
            key = key.strip()
            if not sep:
                raise UsageError(f"--sample {item}: expected KEY=DIST, e.g. "
                                 "robot.mass=normal(20,2)")
            check_key(key, "--sample")
            if key not in BATCHABLE:
                raise UsageError(f"--sample {key}: only keys that vary inside a batch can be "
                                 f"drawn: {', '.join(sorted(BATCHABLE))}")
            if key in keys:
                raise UsageError(f"--sample {key}: given twice")
            try:
                dists.append(parse_dist(text))
            except ValueError as e:
                raise UsageError(f"--sample {item}: {e}") from None
            keys.append(key)
        sweep = Sweep(base, keys, "sample", n, dists=tuple(dists), seed=args.seed)
        _validate_draws(sweep)
        text = (f"{base['name']}: {n:,} variants drawn (seed {args.seed}): "
                + ", ".join(f"{k} ~ {d}" for k, d in zip(keys, dists)))
        return sweep, text
    if args.samples is not None:
        raise UsageError("--samples N is the number of --sample draws: give --sample KEY=DIST")
    scale_text, values_text, list_text = args.scale, args.values, args.list
    if args.vary is None:
        study = STUDIES[args.study or "mass-inertia"]
        vary = study["vary"]
        if not (scale_text or values_text or list_text):
            scale_text, values_text = study.get("scale"), study.get("values")
    else:
        if args.study:
            raise UsageError("--study and --vary exclude each other")
        vary = args.vary
        if not (scale_text or values_text or list_text):
            raise UsageError("--vary needs --scale FROM:TO:N, --values FROM:TO:N or --list V1,V2")
    keys = [k.strip() for k in vary.split(",") if k.strip()]
    if not keys:
        raise UsageError(f"--vary {vary!r}: expected KEY[,KEY...]")
    for key in keys:
        check_key(key, "--vary")
    batched = all(k in BATCHABLE for k in keys)
    if list_text is not None:
        values: list[Any] = parse_list(list_text)
        return _structural(base, keys, values, "list", False), _describe(base, keys, values,
                                                                         "=", batched)
    mode = "scale" if scale_text is not None else "values"
    lo, hi, n = parse_range(scale_text if mode == "scale" else values_text, f"--{mode}")
    sweep = Sweep(base, keys, mode, n, lo=lo, hi=hi)
    if not batched:
        if n > STRUCTURAL_LIMIT:
            raise UsageError(f"--{mode} ...:{n}: {', '.join(k for k in keys if k not in BATCHABLE)}"
                             f" changes the run's structure (one batch per value): at most "
                             f"{STRUCTURAL_LIMIT:,} values")
        values = sweep.factors(0, n).tolist()
        return (_structural(base, keys, values, mode, mode == "scale"),
                _describe(base, keys, values, "x" if mode == "scale" else "=", batched))
    for key in keys:
        v = get_dotted(base, key)
        if mode == "scale" and (isinstance(v, bool) or not isinstance(v, int | float)):
            raise UsageError(f"--scale: {key} is not a number ({v!r}); use --list")
    if n <= 1000:
        variants(base, keys, sweep.factors(0, n).tolist(), mode == "scale")
    else:
        ends = sweep.set_values((0, 0, n))[[0, -1]] if n > 1 else sweep.set_values((0, 0, 1))
        _validate_extremes(base, keys, np.asarray(ends, dtype=float), "sweep")
    ends = sweep.factors(0, n)
    return sweep, _describe(base, keys, [ends[0], ends[-1]], "x" if mode == "scale" else "=",
                            batched, n)


def _describe(base: dict[str, Any], keys: list[str], values: list[Any], op: str, batched: bool,
              n: int | None = None) -> str:
    count = len(values) if n is None else n
    return (f"{base['name']}: sweeping {', '.join(keys)} over {count:,} variants "
            f"({op} {values[0]} .. {values[-1]})"
            + ("" if batched else "; these keys change the run's structure: one batch per value"))


def _structural(base: dict[str, Any], keys: list[str], values: list[Any], mode: str,
                scale: bool) -> Sweep:
    cfgs = variants(base, keys, values, scale)
    try:
        refuse_drivetrain(cfgs)
    except ValueError as e:
        raise UsageError(str(e)) from None
    groups = []
    for members in structure_groups(cfgs):
        group = [cfgs[i] for i in members]
        groups.append((group[0], param_matrix(group), np.array(members, dtype=np.int64)))
    return Sweep(base, keys, mode, len(cfgs), listed=list(values), groups=groups)


def _validate_draws(sweep: Sweep) -> None:
    """Every draw within its key's bounds (a pass over the draws, block by block)."""
    lo = np.full(len(sweep.keys), np.inf)
    hi = np.full(len(sweep.keys), -np.inf)
    where_lo = np.zeros(len(sweep.keys), dtype=np.int64)
    where_hi = np.zeros(len(sweep.keys), dtype=np.int64)
    step = 64 * BLOCK
    for start in range(0, sweep.n, step):
        d = draws(sweep.dists, sweep.seed, start, min(sweep.n, start + step))
        for j in range(d.shape[1]):
            i, k = int(np.argmin(d[:, j])), int(np.argmax(d[:, j]))
            if d[i, j] < lo[j]:
                lo[j], where_lo[j] = d[i, j], start + i
            if d[k, j] > hi[j]:
                hi[j], where_hi[j] = d[k, j], start + k
    for j, key in enumerate(sweep.keys):
        for value, index in ((lo[j], where_lo[j]), (hi[j], where_hi[j])):
            try:
                validate(_with(sweep.base, [key], [float(value)]),
                         f"--sample {key}={sweep.dists[j]}: draw {index} ({key} = {value:g})")
            except ConfigError as e:
                raise UsageError(f"{e}: narrow the distribution (or use uniform(LO,HI))") from None


def set_workers(requested: int | None) -> int:
    """Threads for the kernel: ``requested`` (at least 1), or every core."""
    from .. import kernel

    if requested is not None and requested < 1:
        raise UsageError(f"--workers {requested}: must be at least 1")
    n = requested or os.cpu_count() or 1
    return kernel.set_threads(n) if kernel.available() else n


def _inputs(args: argparse.Namespace, base: dict[str, Any]) -> list[str]:
    found = [p for p in (args.config, args.case) if p and os.path.isfile(p)]
    sources = base.get("_sources", {})
    found += [v for v in sources.values() if isinstance(v, str)]
    return found


def _check_plot(path: str, inputs: list[str], force: bool) -> None:
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".png", ".svg", ".pdf"):
        raise UsageError(f"--plot {path}: unknown extension {ext or '(none)'}: give .png, .svg "
                         "or .pdf")
    outputs.check(path, [("", given) for given in inputs], force=force, option="--plot")


class Gather:
    """What a sweep keeps of its rows: all of them (``--json`` without ``--out``), an evenly
    spaced series for the table and the plot, the statistics, and the rows file."""

    def __init__(self, sweep: Sweep, keep_all: bool, summary: Summary,
                 writer: RowWriter | None) -> None:
        self.sweep, self.keep_all, self.summary, self.writer = sweep, keep_all, summary, writer
        self.stride = max(1, math.ceil(sweep.n / SERIES))
        self.rows: list[tuple[int, Any, list[Any], np.ndarray]] = []  # index, shown, set, cols
        self.pending: dict[int, tuple[ChunkId, np.ndarray]] = {}

    def __call__(self, cid: ChunkId, cols: np.ndarray) -> None:
        sweep = self.sweep
        index = sweep.index(cid)
        shown = sweep.shown(cid)
        sets = sweep.set_values(cid)
        if self.writer is not None:
            self.writer.write(index, sets, shown, cols)
        self.summary.add(cols[:, [COLUMNS.index(c) for c in self.summary.columns]])
        pick = (np.arange(cols.shape[0]) if self.keep_all or not sweep.generated
                else np.nonzero(index % self.stride == 0)[0])
        set_list = sets.tolist()
        for i in pick.tolist():
            # A copy: a view would keep the whole chunk's array alive.
            self.rows.append((int(index[i]), shown[i], set_list[i], cols[i].copy()))

    def sorted_rows(self) -> list[tuple[int, Any, list[Any], np.ndarray]]:
        return sorted(self.rows, key=lambda r: r[0])


def _estimate_memory(sweep: Sweep, keep_all: bool, stats_wanted: bool) -> float:
    chunk = min(CHUNK, sweep.n) * (160 + 200 + 1500 + 800) + 100e6
    kept = sweep.n * KEEP_BYTES if keep_all else SERIES * KEEP_BYTES
    stats = (sweep.n * 19 * 8 if sweep.n <= EXACT_LIMIT else 50e6) if stats_wanted else 0
    return chunk + kept + stats


def run(args: argparse.Namespace) -> int:
    base = load_config(args)
    within = parse_within(args.within)
    if args.max_time is not None and not (args.max_time > 0):
        raise UsageError(f"--max-time {args.max_time}: must be a number of seconds > 0")
    workers = set_workers(args.workers)
    inputs = _inputs(args, base)
    if args.out:
        check_out(args.out, inputs, args.force)
    if args.plot:
        _check_plot(args.plot, inputs, args.force)
        if args.out and os.path.realpath(args.out) == os.path.realpath(args.plot):
            raise UsageError(f"--plot {args.plot}: is also --out: give two different files")
    sweep, described = build_sweep(args, base)
    try:
        refuse_drivetrain([base])
    except ValueError as e:
        raise UsageError(str(e)) from None
    refusal = kernel_refusal(sweep.chunk_base(sweep.chunks()[0]))
    if args.engine == "kernel" and refusal is not None:
        raise UsageError(f"--engine kernel: the compiled kernel cannot run this: {refusal}")
    engine = "numpy" if args.engine == "numpy" or refusal is not None else "kernel"
    keep_all = bool(args.json) and not args.out
    memory = _estimate_memory(sweep, keep_all, sweep.mode == "sample" or bool(within)
                              or bool(args.json))
    if memory > MEMORY_BOUND:
        raise UsageError(f"{sweep.n:,} rows in --json need about {memory / 2**30:.1f} GB: give "
                         "--out FILE.jsonl to stream them (memory then stays bounded)")
    # What the sweep is, printed once its estimate has passed (a refusal is then one line).
    preamble: list[str] = []
    say = (lambda _text: None) if args.quiet else preamble.append
    say(described)
    say(chosen_parameters(base))
    cluster = None
    if args.dask:
        from ..dask_run import connect

        cluster = connect(args.dask, workers)
        where = f"Dask cluster {cluster.describe()}"
    else:
        where = f"{workers} worker{'s' if workers != 1 else ''}" if engine == "kernel" else "1 core"
    say(f"engine: {engine} on {where}" + (f" ({refusal})" if refusal and args.engine == "auto"
                                         else ""))
    # The statistics cost time and memory: gathered where they are shown.
    wanted = sweep.mode == "sample" or bool(within) or bool(args.json)
    summary = Summary([*MEASURE_COLUMNS, "peak_command"] if wanted else [], within, sweep.n)
    writer = RowWriter(args.out, sweep.keys, sweep.mode != "sample") if args.out else None
    gather = Gather(sweep, keep_all, summary, writer)
    stop = threading.Event()
    progress = ProgressETA("sweep", sweep.n, "variants", enabled=not args.quiet)
    try:
        with stop_on_signals(stop) as signals:
            outcome = _run(args, sweep, engine, gather, stop, progress, cluster, memory, say,
                           preamble)
    except BaseException:
        if writer is not None:
            writer.discard()
        raise
    finally:
        progress.finish()
        if cluster is not None:
            cluster.close()
    if writer is not None:
        writer.close()
    if outcome.interrupted:
        name = signal_name(signals.first) if signals.first is not None else "stopped"
        kept = (f"{writer.rows:,} of {sweep.n:,} rows written to {args.out}" if writer
                else f"{outcome.rows:,} of {sweep.n:,} variants done, none kept (--out FILE "
                     "keeps the rows of the chunks done)")
        info(f"hil sweep: interrupted ({name}): {kept}")
        return signals.exit_status or 130
    _report(args, base, sweep, gather, summary, engine, workers, outcome, within)
    return 0


def _run(args: argparse.Namespace, sweep: Sweep, engine: str, gather: Gather,
         stop: threading.Event, progress: ProgressETA, cluster: Any, memory: float,
         say: Callable[[str], None], preamble: list[str]) -> Outcome:
    """Compile (or load) the kernel, time a first chunk, check the estimate, run the rest."""
    import time

    from ..sweep_run import run_local

    t0 = time.monotonic()
    steps = sweep.steps()
    if sweep.generated:
        # A first chunk small enough to finish at once: it times the engine for the estimate.
        first: list[ChunkId] = [(0, 0, min(BLOCK, sweep.n))]
        rest = [(0, s, min(s + CHUNK, sweep.n)) for s in range(first[0][2], sweep.n, CHUNK)]
    else:
        first, rest = [], sweep.chunks()
    done = 0
    if first:
        if engine == "kernel":
            tc = time.monotonic()
            run_chunk(sweep, (0, 0, 1), engine)  # compiled now, or loaded from the cache
            if time.monotonic() - tc > 2.0:
                say(f"kernel compiled in {time.monotonic() - tc:.0f} s (cached for later runs)")
        if cluster is None:
            tc = time.monotonic()
            cols = run_chunk(sweep, first[0], engine)
            seconds = time.monotonic() - tc
            parallel = 1  # the kernel already spread the chunk over the threads
        else:
            # Timed on one of the cluster's workers: the estimate is that worker's speed times
            # the number of workers.
            from ..dask_run import first_chunk

            cols, seconds = first_chunk(cluster, sweep, first[0], engine)
            parallel = max(1, cluster.workers())
        per = seconds / first[0][2]
        gather(first[0], cols)
        done = cols.shape[0]
        estimate = per * (sweep.n - done) / parallel
        ns = 1e9 * per / steps
        say(f"{sweep.n:,} variants x {steps:,} steps: about {human_duration(estimate)} "
             f"({ns:.3g} ns per variant-step{' on one worker' if cluster else ''}), memory "
             f"about {memory / 2**20:,.0f} MB")
        if estimate > args.max_time:
            raise UsageError(
                f"{sweep.n:,} variants x {steps:,} steps: estimated "
                f"{human_duration(estimate)} ({ns:.3g} ns per variant-step), over --max-time "
                f"{args.max_time:g} s: give --max-time {math.ceil(estimate * 1.5)} (or more) "
                "to run it" + ("" if args.out else ", with --out FILE to keep its rows"))
    for line in preamble:
        info(line)
    preamble.clear()
    progress.start(done)
    progress.update(done)
    if cluster is not None:
        from ..dask_run import run_dask

        outcome = run_dask(cluster, sweep, rest, engine, gather, stop,
                           lambda n: progress.update(done + n))
    else:
        outcome = run_local(sweep, rest, engine, gather, stop,
                            lambda n: progress.update(done + n))
    outcome.rows += done
    outcome.seconds = time.monotonic() - t0
    return outcome


def _report(args: argparse.Namespace, base: dict[str, Any], sweep: Sweep, gather: Gather,
            summary: Summary, engine: str, workers: int, outcome: Outcome,
            within: dict[str, float]) -> None:
    rows = gather.sorted_rows()
    stats = summary.result()
    steps = sweep.steps()
    rate = 1e9 * outcome.seconds / max(1, sweep.n * steps)
    if args.quiet:
        info(f"{sweep.n:,} variants in {human_duration(outcome.seconds)}"
             + (f", rows in {args.out}" if args.out else ""))
    else:
        if sweep.mode != "sample":
            info(_rows_table(sweep, rows))
        if sweep.mode == "sample" or within:
            info(_summary_table(stats))
        info(f"{sweep.n:,} variants x {steps:,} steps in {human_duration(outcome.seconds)} "
             f"({rate:.3g} ns per variant-step, all included)"
             + (f"; {gather.writer.rows:,} rows written to {args.out}" if gather.writer else ""))
    for key, w in stats["within"].items():
        info(f"within {key} <= {w['tolerance']:g}: {w['count']:,} of {sweep.n:,} variants "
             f"({100 * (w['fraction'] or 0):.2f} %)")
    if args.plot:
        from ..plots import plot_histograms

        title = f"{base['name']}: {base['control']['model']} controller"
        if sweep.mode == "sample":
            names = ["plan.norm.rmse", "plan.norm.mae", "plan.norm.epae"]
            names += [k for k in within if k not in names]
            plot_histograms({k: summary.sample(summary.columns.index(k)) for k in names},
                            stats, within, args.plot,
                            title=f"{title}, {sweep.n:,} draws: "
                            + ", ".join(f"{k} ~ {d}" for k, d in zip(sweep.keys, sweep.dists)))
        else:
            _plot_sweep(args.plot, base, sweep, rows, title)
        info(f"plot written to {args.plot}")
    if args.json:
        out: dict[str, Any] = {
            "parameters": public(base),
            "vary": sweep.keys,
            "mode": sweep.mode,
            "variants": sweep.n,
            "steps": steps,
            "engine": engine,
            "workers": workers,
            "dask": args.dask,
            "seconds": outcome.seconds,
            "ns_per_variant_step": rate,
            "summary": stats,
        }
        if sweep.mode == "sample":
            out["sample"] = {k: str(d) for k, d in zip(sweep.keys, sweep.dists)}
            out["seed"] = sweep.seed
        if gather.writer is not None:
            out["out"] = {"path": args.out, "rows": gather.writer.rows,
                          "format": gather.writer.format}
        else:
            with_value = sweep.mode != "sample"
            out["rows"] = [
                json_row(i, sweep.keys, s, v, c.tolist(), bool(at_rest(c[None, :])[0]),
                         with_value)
                for i, v, s, c in rows
            ]
        emit_json(out)


def _rows_table(sweep: Sweep, rows: list[tuple[int, Any, list[Any], np.ndarray]]) -> str:
    shown = rows
    note = ""
    if len(rows) > 41:
        pick = np.unique(np.linspace(0, len(rows) - 1, 21).round().astype(int))
        shown = [rows[i] for i in pick.tolist()]
        note = (f"\n({len(shown)} of {sweep.n:,} rows, evenly spaced; all of them with --out "
                "or --json)")
    cols = ["plan.x.rmse", "plan.y.rmse", "plan.norm.rmse", "plan.x.epae", "plan.y.epae",
            "plan.norm.epae", "peak_command"]
    header = ["scale" if sweep.mode == "scale" else "value", "RMSE x", "RMSE y", "RMSE norm",
              "EPAE x", "EPAE y", "EPAE norm", "peak cmd", "at rest"]
    body = []
    for _, value, _, c in shown:
        body.append([value, *(float(c[COLUMNS.index(k)]) for k in cols),
                     bool(at_rest(c[None, :])[0])])
    return table(header, body) + note


def _summary_table(stats: dict[str, Any]) -> str:
    header = ["measure", "p5", "p50", "p95", "max"]
    body = [[name, s["p5"], s["p50"], s["p95"], s["max"]]
            for name, s in stats["measures"].items() if name.startswith("plan.")
            or name == "peak_command"]
    return (f"percentiles over {stats['variants']:,} variants ({stats['percentiles']}):\n"
            + table(header, body))


def _plot_sweep(path: str, base: dict[str, Any], sweep: Sweep,
                rows: list[tuple[int, Any, list[Any], np.ndarray]], title: str) -> None:
    from ..plots import plot_sweep

    keys = sweep.keys
    truth = [
        str(get_dotted(base, "plant." + k.split(".", 1)[1]))
        for k in keys
        if k.startswith("robot.") and k.split(".", 1)[1] in base["plant"]
    ]
    if sweep.mode == "scale":
        label = f"scale of {', '.join(keys)} (model / truth)"
        nominal: Any = 1.0
    else:
        label = f"{', '.join(keys)}" + (f" (model); truth {', '.join(truth)}" if truth else "")
        nominal = get_dotted(base, keys[0])
    values = [r[1] for r in rows]
    dict_rows = [json_row(i, keys, s, v, c.tolist(), bool(at_rest(c[None, :])[0]), True)
                 for i, v, s, c in rows]
    plot_sweep(values, dict_rows, label, path, title=f"{title}: sensitivity", nominal=nominal)
