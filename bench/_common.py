"""What the benchmarks share: one BLAS thread, the project's packages on the import path,
the machine record, the results file and the plain-text table.

A bench imports this module before numpy (``one_blas_thread`` must run first) and runs as
a script (``python bench/bench_x.py``), so this folder is already on ``sys.path``.
"""

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / 'bench' / 'results'


def one_blas_thread() -> None:
    """One core: keep BLAS from spreading small matmuls over threads. Call before numpy
    is imported (the variables are read when it loads)."""
    for var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        os.environ.setdefault(var, '1')


def add_import_paths(*packages: str) -> None:
    """Put the named source folders (relative to the repository) first on ``sys.path``, in
    the order given, so the bench runs without an install (the core by default)."""
    for package in packages or ('src/matatee_core',):
        sys.path.insert(0, str(ROOT / package))


def bench_setup(*packages: str) -> None:
    """The start of a timing bench: one BLAS thread (so call it before numpy is imported)
    and the packages on the import path (add_import_paths)."""
    one_blas_thread()
    add_import_paths(*packages)


def _numpy_version() -> str:
    import numpy as np  # only once the bench has imported it, after one_blas_thread

    return np.__version__


def _load_average() -> float | None:
    return os.getloadavg()[0] if hasattr(os, 'getloadavg') else None


# What a results file may say about the machine it ran on, by the key it uses.
MACHINE_FIELDS = {
    'python': platform.python_version,
    'numpy': _numpy_version,
    'machine': platform.machine,
    'processor': lambda: platform.processor() or platform.machine(),
    'cpu_count': os.cpu_count,
    'load_average_1min': _load_average,
}


def machine(*fields: str) -> dict:
    """The named entries of MACHINE_FIELDS, in the order given."""
    return {name: MACHINE_FIELDS[name]() for name in fields}


def timestamp() -> str:
    return time.strftime('%Y-%m-%dT%H:%M:%S%z')


def write_results(path: Path, result: dict, newline: str = '\n', **dumps_options) -> Path:
    """Write `result` as indented JSON to `path` (its folder made if missing)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2, **dumps_options) + newline)
    return path


def print_table(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> None:
    """Text columns, left-aligned: every column but the last padded to its widest cell in
    `rows` (the header does not widen a column)."""
    widths = [max(len(r[k]) for r in rows) for k in range(len(header) - 1)]

    def line(cells: tuple[str, ...]) -> str:
        padded = [f'{c:<{w}}' for c, w in zip(cells, widths, strict=False)]
        return '  '.join([*padded, cells[-1]])

    print(line(header))
    for row in rows:
        print(line(row))


def parser(doc: str, seconds: float | None = None, seconds_help: str = 'time per measurement'):
    """The bench's argument parser: its docstring's first line as the description, and
    ``--seconds`` (the timing budget) when a default is given."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    if seconds is not None:
        ap.add_argument('--seconds', type=float, default=seconds, help=seconds_help)
    return ap


# Seed discipline (issue 16 item 2): a filter, calibration or controller change may be tuned on
# the TUNING seeds only; the README reports the REPORT seeds, never used for tuning. A seed is a
# bench's rig seed (the sim's seed and rig_seed: the drawn rig and its noise) or, where a bench
# has no rig to draw, the seed of its only random stream (its docstring says which).
TUNING_SEEDS = tuple(range(0, 10))
REPORT_SEEDS = tuple(range(100, 105))
SEED_SETS = {'tuning': TUNING_SEEDS, 'report': REPORT_SEEDS}


def _seed_subset(name: str):
    """The argparse type of --<name>-seeds: '0,2,5-7' -> (0, 2, 5, 6, 7), every seed in the
    set `name` (an error naming the strays otherwise)."""

    def parse(text: str) -> tuple[int, ...]:
        seeds = []
        for part in text.split(','):
            lo, sep, hi = part.strip().partition('-')
            try:
                seeds += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f'{text!r}: seeds are integers or ranges a-b, comma-separated'
                ) from None
        outside = [k for k in seeds if k not in SEED_SETS[name]]
        if outside or not seeds:
            raise argparse.ArgumentTypeError(
                f'{text!r}: {outside or "no seed"} not in the {name} set {_span(SEED_SETS[name])}'
            )
        return tuple(dict.fromkeys(seeds))

    return parse


def _span(seeds: tuple[int, ...]) -> str:
    """'0-9' for a run of consecutive seeds, else '0,2,5'."""
    s = list(seeds)
    if len(s) > 1 and s == list(range(s[0], s[-1] + 1)):
        return f'{s[0]}-{s[-1]}'
    return ','.join(map(str, s))


def add_seed_options(
    ap: argparse.ArgumentParser,
    default: str = 'both',
    tuning: tuple[int, ...] | None = None,
    report: tuple[int, ...] | None = None,
) -> None:
    """Add ``--seeds tuning|report|both`` (the set(s) to run, `default`) and ``--tuning-seeds`` /
    ``--report-seeds`` (a subset of a set, e.g. 0-2; default `tuning` / `report`, None = the
    whole set) to a bench's parser; seed_sets() reads them back."""
    if default not in (*SEED_SETS, 'both'):
        raise ValueError(f'default {default!r}: one of tuning, report, both')
    for name, subset in (('tuning', tuning), ('report', report)):
        if subset is not None and (not subset or not set(subset) <= set(SEED_SETS[name])):
            raise ValueError(f'{name} subset {subset}: not within {SEED_SETS[name]}')
    ap.add_argument(
        '--seeds',
        choices=(*SEED_SETS, 'both'),
        default=default,
        help=f'seed set(s) to run: tuning {_span(TUNING_SEEDS)} (the only seeds to tune on), '
        f'report {_span(REPORT_SEEDS)} (never tuned on), or both (default {default})',
    )
    for name, subset in (('tuning', tuning), ('report', report)):
        ap.add_argument(
            f'--{name}-seeds',
            type=_seed_subset(name),
            default=None if subset is None else tuple(subset),
            metavar='LIST',
            help=f'run these of the {name} seeds only, e.g. {_span(SEED_SETS[name][:3])} '
            f'(default {_span(subset or SEED_SETS[name])})',
        )


def seed_sets(args: argparse.Namespace) -> dict[str, tuple[int, ...]]:
    """The seed sets that add_seed_options' arguments chose, by name (tuning first): each the
    whole set or the subset given."""
    names = tuple(SEED_SETS) if args.seeds == 'both' else (args.seeds,)
    return {n: getattr(args, f'{n}_seeds') or SEED_SETS[n] for n in names}


def seed_record(sets: dict[str, tuple[int, ...]]) -> dict:
    """What a results file says about its seeds: the set(s) run ('tuning', 'report' or 'both'),
    their seeds by set, and the two sets' definitions."""
    return {
        'seed_set': next(iter(sets)) if len(sets) == 1 else 'both',
        'seeds': {name: list(s) for name, s in sets.items()},
        'tuning_seeds': list(TUNING_SEEDS),
        'report_seeds': list(REPORT_SEEDS),
    }


def headline_set(sets: dict[str, tuple[int, ...]]) -> str:
    """The set whose figures a results file keeps under its former keys: report if it ran."""
    return 'report' if 'report' in sets else next(iter(sets))


def pooled_mean_std(pairs: list[tuple[float, float]], counts: list[int] | None = None):
    """Mean and std of the samples of several runs pooled, from each run's (mean, std) and its
    sample count (default: equal counts); (nan, nan) without a run."""
    import math

    import numpy as np

    if not pairs:
        return math.nan, math.nan
    m = np.array([p[0] for p in pairs], float)
    s = np.array([p[1] for p in pairs], float)
    w = np.ones(len(pairs)) if counts is None else np.asarray(counts, float)
    mean = float(np.sum(w * m) / np.sum(w))
    var = float(np.sum(w * (s**2 + m**2)) / np.sum(w)) - mean**2
    return mean, math.sqrt(max(var, 0.0))
