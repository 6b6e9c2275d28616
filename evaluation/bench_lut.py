"""``python -m skin_shading bench lut``: LUT generation against the fair baseline, and the targets.

Times ``skin_shading.core.lut.generate`` (ring and sphere) and the fair baseline (GPU Pro 2's uniform
quadrature over +-pi in numpy, :func:`baseline_rows`), and reports each one's max error against the
converged reference ``pre_integrated`` on the same grid.  The arguments are parsed by
``skin_shading.cli`` (``_add_bench``), which forwards the parsed namespace to :func:`run`.  numpy only.

Steps of :func:`run`: :func:`parse_options` (refused values: ``CommandError``, exit status 2),
:func:`print_header`, :meth:`LutBenchmark.time_generate` and :meth:`LutBenchmark.time_baselines`,
:func:`print_table`, :func:`check_targets` (exit status 0, or 1 when a target fails).
"""

from __future__ import annotations

import math
import os
import statistics
import time
from dataclasses import dataclass

import numpy as np

from skin_shading.cli import CommandError
from skin_shading.core.lut import MAX_LUT_SIZE, LutAxes, _angular_sphere, generate, pre_integrated
from skin_shading.core.profile import DEON_SKIN

#: Largest sample count of the baseline in ``bench lut`` (20000 takes about 12 s at 256^2).
MAX_NAIVE_SAMPLES = 200_000


# ---------------------------------------------------------------------------- the fair baseline


def baseline_rows(axes, samples: int, profile, model: str = "ring", rows=None) -> np.ndarray:
    """The fair baseline: GPU Pro 2's quadrature as a competent engineer writes it first, in numpy.

    ``samples`` uniform midpoints over +-pi (sphere: over [0, pi] in the polar angle, with the
    closed-form azimuthal mean ``lut._angular_sphere`` as the angular factor), the profile's
    weights computed once per row, all texels of a row at once (one (W, samples) product per
    row), divided by the discrete sum of the weights.  Every row is computed (or only the row
    indices ``rows``, for the sample-count search); row 0 (r = inf) is saturate(N.L).  Returns
    float64 (H, W, 3), or (len(rows), W, 3).
    """
    variances, weights = profile.variance_array, profile.weight_array
    ndotl, radius = axes.ndotl_at(), axes.radius_at()
    if rows is not None:
        radius = radius[np.asarray(rows)]
    theta = np.arccos(ndotl)[:, None]
    if model == "ring":
        x = -np.pi + (np.arange(samples) + 0.5) * (2.0 * np.pi / samples)
        norm = np.sqrt(2.0 * np.pi * variances)
    else:
        x = (np.arange(samples) + 0.5) * (np.pi / samples)
        norm = 2.0 * np.pi * variances
    out = np.empty((radius.size, axes.width, 3))
    for i, r in enumerate(radius):
        if not np.isfinite(r):
            out[i] = np.maximum(ndotl, 0.0)[:, None]
            continue
        chord = 2.0 * r * np.sin(0.5 * np.abs(x))
        scatter = (np.exp(-(chord * chord)[:, None] / (2.0 * variances)) / norm) @ weights  # (S, 3)
        if model == "ring":
            angular = np.maximum(np.cos(theta + x), 0.0)  # (W, S)
        else:
            scatter *= np.sin(x)[:, None]
            angular = _angular_sphere(x, theta)
        out[i] = (angular @ scatter) / scatter.sum(axis=0)
    return out


def reference_rows(height: int, full: bool) -> np.ndarray:
    """Rows the reference is evaluated on: all, or rows 0-8 (the largest radii, where uniform grids
    fail), every 8th row and the last (r = r_min)."""
    if full:
        return np.arange(height)
    return np.array(sorted(set(range(min(9, height))) | set(range(0, height, 8)) | {height - 1}))


def find_baseline_samples(axes, profile, model, rows, reference, tol, start=1000):
    """The baseline's sample count for an accuracy: (samples, trail), samples the smallest count
    (to about 2 %) whose max error on the rows ``rows`` (``reference`` there, (len(rows), W, 3))
    is <= ``tol``, or None if none up to ``MAX_NAIVE_SAMPLES`` is; trail lists (samples, error).

    Counts grow by sqrt(2) from ``start`` until one is accurate enough, then bisect between the
    last two.  The uniform rule's error is not monotone in the count (the kinks of saturate fall
    between samples differently), so a bisected count may be a lucky one: in the baseline's favour.
    """
    trail = []

    def accurate(k):
        err = float(np.abs(baseline_rows(axes, k, profile, model, rows) - reference).max())
        trail.append((k, err))
        return err <= tol

    lo, hi, step = None, start, 0
    while not accurate(hi):
        if hi >= MAX_NAIVE_SAMPLES:
            return None, trail
        step += 1
        lo, hi = hi, min(MAX_NAIVE_SAMPLES, int(round(start * 2 ** (step / 2))))
    while lo is not None and hi - lo > max(50, 0.02 * hi):
        mid = (lo + hi) // 2
        if accurate(mid):
            hi = mid
        else:
            lo = mid
    return hi, trail


def timed(fn, repeats: int):
    """(result of the last run, list of run times in ms): ``repeats`` runs (at least 1)."""
    times, result = [], None
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        result = fn()
        times.append((time.perf_counter() - start) * 1e3)
    return result, times


# ------------------------------------------------------------------------------------ options


@dataclass(frozen=True)
class Options:
    """The checked options of ``bench lut`` (see ``skin_shading.cli._add_bench`` for their meaning)."""

    sizes: list
    baseline_samples: list  # fixed sample counts
    auto: bool  # also search the smallest count reaching ``tol``
    baseline_sizes: list
    tol: float
    slow_max_size: int
    repeats: int
    slow_repeats: int


def _int_list(text: str) -> list:
    return [int(v) for v in text.split(",") if v.strip()]


def parse_options(args) -> Options:
    """The parsed command line checked: an ``Options``, or a ``CommandError`` saying what is refused."""
    words = [v.strip() for v in args.baseline_samples.split(",") if v.strip()]
    auto = "auto" in words
    try:
        sizes = _int_list(args.sizes)
        baseline_samples = [int(v) for v in words if v != "auto"]
        baseline_sizes = _int_list(args.baseline_sizes)
    except ValueError:
        raise CommandError(
            "--sizes, --baseline-samples and --baseline-sizes take comma-separated integers "
            "(--baseline-samples also 'auto')"
        ) from None
    if not sizes or min(sizes) < 2 or max(sizes) > MAX_LUT_SIZE:
        raise CommandError(f"--sizes must list LUT sizes between 2 and {MAX_LUT_SIZE}")
    if baseline_sizes and (min(baseline_sizes) < 2 or max(baseline_sizes) > MAX_LUT_SIZE):
        raise CommandError(f"--baseline-sizes (--naive-size) must be between 2 and {MAX_LUT_SIZE}")
    if (not baseline_samples and not auto) or (
        baseline_samples and (min(baseline_samples) < 2 or max(baseline_samples) > MAX_NAIVE_SAMPLES)
    ):
        raise CommandError(
            f"--baseline-samples (--naive-samples) must list sample counts between 2 and {MAX_NAIVE_SAMPLES} "
            "and/or 'auto'"
        )
    tol = args.baseline_tol
    if not (math.isfinite(tol) and tol > 0):
        raise CommandError("--baseline-tol must be a positive number")
    return Options(sizes, baseline_samples, auto, baseline_sizes, tol, args.slow_max_size, args.repeats,
                   args.slow_repeats)


# -------------------------------------------------------------------------------- measurements


class LutBenchmark:
    """The runs of one ``bench lut``: ``runs`` (dicts: method, model, n, times in ms, err, kind "fast",
    "baseline" or "ref") and the cached references (``refs``: (model, n) -> (rows, values, ms))."""

    def __init__(self, options: Options, profile=DEON_SKIN):
        self.options = options
        self.profile = profile
        self.refs = {}
        self.runs = []

    def reference(self, model, n):
        """pre_integrated on the n x n grid (ring order 32, sphere order 64), all rows or a subset."""
        if (model, n) not in self.refs:
            axes = LutAxes(n, n)
            rows = reference_rows(n, n <= self.options.slow_max_size)
            nl, rr = np.meshgrid(axes.ndotl_at(), axes.radius_at()[rows])
            start = time.perf_counter()
            values = pre_integrated(nl, rr, self.profile, model, 32 if model == "ring" else 64)
            self.refs[model, n] = (rows, values, (time.perf_counter() - start) * 1e3)
        return self.refs[model, n]

    def max_error(self, model, n, data) -> float:
        rows, values, _ = self.reference(model, n)
        d = np.asarray(data, dtype=np.float64)[rows]
        return float(np.abs(d - values).max()) if np.all(np.isfinite(d)) else float("nan")

    def measure(self, method, model, n, fn, repeats, kind):
        if kind == "fast":
            fn()  # warm-up: first calls of numpy routines, page faults of fresh arrays
        data, times = timed(fn, repeats)
        data = data.data if hasattr(data, "data") else data
        self.runs.append(dict(method=method, model=model, n=n, times=times, err=self.max_error(model, n, data),
                              kind=kind))

    def sphere_sizes(self) -> list:
        return [n for n in self.options.sizes if n <= self.options.slow_max_size]

    def time_generate(self):
        """``generate`` at every size (ring), and at the sizes up to ``--slow-max-size`` (sphere)."""
        for n in self.options.sizes:
            self.measure("generate", "ring", n, lambda n=n: generate(n, n, self.profile, "ring"),
                         self.options.repeats, "fast")
        for n in self.sphere_sizes():
            self.measure("generate", "sphere", n, lambda n=n: generate(n, n, self.profile, "sphere"),
                         self.options.repeats, "fast")

    def measure_baseline(self, model, n, samples):
        self.measure(
            f"baseline, {samples} samples",
            model,
            n,
            lambda: baseline_rows(LutAxes(n, n), samples, self.profile, model),
            self.options.slow_repeats,
            "baseline",
        )

    def time_baselines(self):
        """The baseline at the fixed sample counts, then (``auto``) at the searched one, per model and size."""
        sphere_sizes = self.sphere_sizes()
        for model in ("ring", "sphere"):
            for n in self.options.baseline_sizes:
                if model == "sphere" and n not in sphere_sizes:
                    continue
                for k in self.options.baseline_samples:
                    self.measure_baseline(model, n, k)
                if self.options.auto:
                    self.time_auto_baseline(model, n)

    def time_auto_baseline(self, model, n):
        """Search the smallest sample count reaching ``tol`` on a subset of rows, then time it on every
        row, 10 % more samples at a time (up to 4 runs) while a row outside the search misses ``tol``."""
        tol = self.options.tol
        ref_rows, values, _ = self.reference(model, n)
        search_rows = reference_rows(n, False)
        k, trail = find_baseline_samples(
            LutAxes(n, n), self.profile, model, search_rows, values[np.searchsorted(ref_rows, search_rows)], tol
        )
        print(
            f"baseline search, {model} {n}x{n}, max err on {len(search_rows)} rows: "
            + ", ".join(f"{s}: {e:.1e}" for s, e in trail)
            + (f" -> {k} samples" if k else f": none up to {MAX_NAIVE_SAMPLES} reaches {tol:.0e}"),
            flush=True,
        )
        for _ in range(4 if k else 0):  # a row outside the search may need more samples
            self.measure_baseline(model, n, k)
            if self.runs[-1]["err"] <= tol or k >= MAX_NAIVE_SAMPLES:
                break
            print(f"  {k} samples: max err {self.runs[-1]['err']:.1e} on every row; 10 % more", flush=True)
            k = min(MAX_NAIVE_SAMPLES, int(round(k * 1.1)))

    def add_reference_runs(self):
        """One row per reference computed (its time; no error: it is the reference)."""
        for (model, n), (rows, _, ms) in self.refs.items():
            part = "" if len(rows) == n else f", {len(rows)} of {n} rows"
            self.runs.append(dict(method=f"pre_integrated (reference{part})", model=model, n=n, times=[ms],
                                  err=None, kind="ref"))

    def fair_baseline(self, run):
        """(baseline run, fair): the fastest baseline run of the same model and size whose error is at
        most max(run's error, tol) (fair: True); failing that, the most accurate one (fair: False)."""
        same = [
            b for b in self.runs
            if b["kind"] == "baseline" and b["model"] == run["model"] and b["n"] == run["n"]
            and not math.isnan(b["err"])
        ]
        fair = [b for b in same if b["err"] <= max(run["err"], self.options.tol)]
        if fair:
            return min(fair, key=lambda b: statistics.median(b["times"])), True
        return (min(same, key=lambda b: b["err"]), False) if same else (None, False)

    def fast_run(self, model, n):
        """The ``generate`` run of ``model`` at n x n, or None."""
        return next((r for r in self.runs if r["kind"] == "fast" and r["model"] == model and r["n"] == n), None)


# ------------------------------------------------------------------------------------- output


def print_header(bench: LutBenchmark):
    tol = bench.options.tol
    print(
        f"bench lut: profile {bench.profile.name}, min radius 1 mm, {os.cpu_count()} cores (a shared machine: "
        "compare the ratios, measured in the same run)\n"
        "reference: pre_integrated on the same grid (split Gauss-Legendre; ring order 32, converged to "
        "~1e-15; sphere order 64, ~5e-10; both checked against adaptive scipy quad in tests/test_lut.py)\n"
        "baseline: GPU Pro 2's quadrature in numpy, N uniform midpoints over +-pi (sphere: over [0, pi] "
        "in polar angle, azimuth in closed form), profile weights once per row, a row's texels x samples "
        "at once, every row computed"
        + (f"; 'auto' N: the smallest reaching max err <= {tol:.0e}, searched on rows 0-8, every 8th and "
           "the last, then checked on every row" if bench.options.auto else ""),
        flush=True,
    )


def _ms_text(ms) -> str:
    return f"{ms:.1f}" if ms < 100 else f"{ms:.0f}"


def _speed_up_text(bench: LutBenchmark, run) -> str:
    """The "x fair baseline" cell of a ``generate`` run ("-" for the others)."""
    if run["kind"] != "fast":
        return "-"
    base, fair = bench.fair_baseline(run)
    if base is None:
        return "(baseline not run at this size)"
    x = statistics.median(base["times"]) / statistics.median(run["times"])
    ratio = f"{x:.0f}x" if x >= 10 else f"{x:.1f}x"
    ratio += f" vs {base['method'][len('baseline, '):]}"
    ratio += "" if fair else f" (less accurate than {max(run['err'], bench.options.tol):.0e}: not fair)"
    return ratio


TABLE_HEADER = ("method", "model", "size", "runs", "ms median", "min-max", "max err", "x fair baseline")
TABLE_ALIGNS = ("<", "<", ">", ">", ">", ">", ">", "<")


def _table_row(bench: LutBenchmark, run) -> tuple:
    t, err = run["times"], run["err"]
    return (
        run["method"],
        run["model"],
        f"{run['n']}x{run['n']}",
        str(len(t)),
        _ms_text(statistics.median(t)),
        f"{_ms_text(min(t))}-{_ms_text(max(t))}" if len(t) > 1 else "-",
        "-" if err is None else ("NaN" if math.isnan(err) else f"{err:.1e}"),
        _speed_up_text(bench, run),
    )


def print_table(bench: LutBenchmark):
    """Every run, aligned, then what the columns mean."""
    table = [TABLE_HEADER] + [_table_row(bench, run) for run in bench.runs]
    widths = [max(len(r[c]) for r in table) for c in range(len(TABLE_HEADER))]
    print()
    for k, r in enumerate(table):
        print("  ".join(f"{cell:{a}{w}}" for cell, a, w in zip(r, TABLE_ALIGNS, widths)).rstrip())
        if k == 0:
            print("  ".join("-" * w for w in widths))
    subsets = [f"{n}x{n} on {len(rows)} of {n} rows" for (model, n), (rows, _, _) in bench.refs.items()
               if len(rows) < n]
    print(
        "max err: max |D - reference| over every texel and channel the reference covers"
        + (f" (reference on a subset of rows, every column: {', '.join(sorted(set(subsets)))}: "
           "rows 0-8, every 8th and the last)" if subsets else "")
        + f";\nx fair baseline: median baseline time / median time, against the fastest baseline run whose "
        f"max err is at most max(generate's, {bench.options.tol:.0e}) (equal or better accuracy than the fast "
        "path, or than the tolerance)"
    )


# ------------------------------------------------------------------------------------ targets


class Verdicts:
    """PASS/FAIL texts; ``status`` becomes 1 at the first failure."""

    def __init__(self):
        self.status = 0

    def __call__(self, ok: bool) -> str:
        if not ok:
            self.status = 1
        return "PASS" if ok else "FAIL"


def _check_ring256(bench: LutBenchmark, run, verdict: Verdicts):
    """256x256 ring: within 1e-5, >= 100x the fair baseline at equal or better accuracy, <= 100 ms."""
    ms, err = statistics.median(run["times"]), run["err"]
    print(f"256x256 ring within 1e-5 of the reference: max err {err:.1e} [{verdict(err <= 1e-5)}]")
    base, fair = bench.fair_baseline(run)
    fair = fair and base["err"] <= max(err, 1e-5)
    if base is not None and fair:
        ratio = statistics.median(base["times"]) / ms
        worst = min(base["times"]) / max(run["times"])
        print(
            f"256x256 ring >= 100x the fair baseline at equal or better accuracy: {ratio:.0f}x "
            f"({ms:.1f} ms vs {statistics.median(base['times']):.0f} ms, {base['method']}, err "
            f"{base['err']:.1e} <= {max(err, 1e-5):.0e}, generate's {err:.1e}; slowest generate vs "
            f"fastest baseline run: {worst:.0f}x) [{verdict(ratio >= 100)}]"
        )
    else:
        print("256x256 ring >= 100x the fair baseline: no baseline run at 256x256 within "
              f"{max(err, 1e-5):.0e} to compare with (run --baseline-samples auto) [{verdict(False)}]")
    print(f"256x256 ring within 1e-4 in {ms:.1f} ms (target <= 100 ms) [{verdict(err <= 1e-4 and ms <= 100)}]")


def check_targets(bench: LutBenchmark) -> int:
    """Print the targets met or missed by the runs there are; 0 when all pass, else 1."""
    print()
    verdict = Verdicts()
    ring256 = bench.fast_run("ring", 256)
    ring1024 = bench.fast_run("ring", 1024)
    sphere256 = bench.fast_run("sphere", 256)
    if ring256 is not None:
        _check_ring256(bench, ring256, verdict)
    if ring1024 is not None:
        ms, err = statistics.median(ring1024["times"]), ring1024["err"]
        print(
            f"1024x1024 ring within 1e-5 in <= 0.3 s: {ms:.0f} ms, max err {err:.1e} "
            f"[{verdict(err <= 1e-5 and ms <= 300)}]"
        )
    if sphere256 is not None:
        ms, err = statistics.median(sphere256["times"]), sphere256["err"]
        print(
            f"256x256 sphere within 1e-5 in <= 0.5 s: {ms:.0f} ms, max err {err:.1e} "
            f"[{verdict(err <= 1e-5 and ms <= 500)}]"
        )
    return verdict.status


# -------------------------------------------------------------------------------------- command


def run(args) -> int:
    """``bench lut`` with the namespace ``skin_shading.cli`` parsed: 0 when every target passes, 1 if one
    fails; refused options raise ``CommandError`` (exit status 2)."""
    bench = LutBenchmark(parse_options(args))
    print_header(bench)
    bench.time_generate()
    bench.time_baselines()
    bench.add_reference_runs()
    print_table(bench)
    return check_targets(bench)
