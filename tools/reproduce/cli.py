"""`geol1 reproduce {case1,case2,sweep,step,all} --out DIR [--quick] [--seed N]`.

Each case writes `DIR/<case>/` (PNG figures named after the paper's figure labels and a
`metrics.json` with the claims and their verdicts); `all` also writes `DIR/report.md`. The exit
status is 0 when every case ran, whatever the verdicts (a FAIL is a finding, not a crash); 2 on a
bad argument or case file. `--strict` makes any FAIL exit 1.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

from geol1.config import arg_number

CHOICES = ("case1", "case2", "sweep", "step", "all")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("case", choices=CHOICES, help="which part of Section V to reproduce")
    p.add_argument("--out", required=True, type=Path, help="output directory (created)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: shorter horizons and a coarser sweep grid (CI)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed recorded in the results (the Section V runs are deterministic: "
                        "no sensor noise; `geol1 bench sweep --seed` picks its differential sample)")
    p.add_argument("--workers", type=arg_number(int, minimum=1, allow_min=True, what="an integer"), default=None,
                   help="processes (default: the case file's, 2)")
    p.add_argument("--case-file", type=Path, default=None,
                   help="use this TOML instead of tools/reproduce/cases/<case>.toml (single case only)")
    p.add_argument("--strict", action="store_true", help="exit 1 if any claim FAILs")
    p.add_argument("--rejudge", action="store_true",
                   help="no simulation: re-check the claims of the metrics.json already in --out "
                        "(and rewrite report.md for 'all')")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def run_cases(names: list[str], out: Path, *, quick: bool, seed: int, workers: int | None,
              case_file: Path | None = None, quiet: bool = False):
    """Run the named cases, write each case's metrics.json; returns the CaseResults."""
    from geol1.tools.reproduce.config import load_case
    from geol1.tools.reproduce.report import write_metrics
    from geol1.tools.reproduce.runs import RUNNERS

    from geol1.tools.reproduce.runs import circle_traces

    results = []
    cases = {name: load_case(name, case_file) for name in names}
    circles = [cases[n] for n in names if n in ("case1", "case2")]
    shared = {}
    if len(circles) > 1:
        # one pool for both circle cases: their six runs keep both cores busy
        t0 = time.perf_counter()
        shared = circle_traces(circles, quick, 2 if workers is None else workers, quiet)
        pool_s = (time.perf_counter() - t0) / len(circles)
    for name in names:
        case = cases[name]
        d = out / name
        d.mkdir(parents=True, exist_ok=True)
        kw = {} if workers is None else {"workers": workers}
        if name in ("case1", "case2") and shared:
            kw["traces"] = shared
        res = RUNNERS[name](case, d, quick=quick, seed=seed, quiet=quiet, **kw)
        if name in ("case1", "case2") and shared:
            res.elapsed_s += pool_s  # its share of the joint pool
        write_metrics(res, d)
        results.append(res)
        if not quiet:
            npass = sum(c.passed for c in res.claims)
            print(f"[{name}] done in {res.elapsed_s:.1f} s: {npass}/{len(res.claims)} claims PASS -> {d}",
                  file=sys.stderr, flush=True)
    return results


def run(args: argparse.Namespace) -> int:
    from geol1.config import ConfigError

    import numpy as np

    names = ["case1", "case2", "sweep", "step"] if args.case == "all" else [args.case]
    if args.case_file is not None and len(names) > 1:
        print("geol1 reproduce: --case-file works with a single case", file=sys.stderr)
        return 2
    out: Path = args.out
    t0 = time.perf_counter()
    header_extra = {}
    if args.rejudge:
        from geol1.tools.reproduce.report import rejudge

        results = rejudge(out, names)
        if not results:
            print(f"geol1 reproduce: error: no metrics.json under {out}", file=sys.stderr)
            return 1
        quick = bool(results[0].metrics.get("quick", False))
        header_extra["quick"] = quick
    else:
        try:
            results = run_cases(names, out, quick=args.quick, seed=args.seed, workers=args.workers,
                                case_file=args.case_file, quiet=args.quiet)
        except ConfigError as exc:
            print(f"geol1 reproduce: error: {exc}", file=sys.stderr)
            return 1
    claims = [c for r in results for c in r.claims]
    if args.case == "all":
        from geol1.tools.reproduce.report import write_report

        cmd = "geol1 reproduce all --out " + str(out) + (" --quick" if args.quick else "") + f" --seed {args.seed}"
        hdr = {"command": cmd, "quick": args.quick, "seed": args.seed,
               "python": platform.python_version(), "numpy": np.__version__,
               "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores", **header_extra}
        if args.rejudge:
            hdr["command"] = cmd.replace("--seed", "(re-judged) --seed")
            if header_extra.get("quick"):
                hdr["command"] = hdr["command"].replace(" --seed", " --quick --seed")
        p = write_report(results, out, hdr)
        print(f"report: {p}", file=sys.stderr)
    for c in claims:
        print(f"{c.verdict}  {c.case}: {c.claim} -- measured {c.measured}")
    print(f"{sum(c.passed for c in claims)}/{len(claims)} claims PASS in {time.perf_counter() - t0:.1f} s")
    if args.strict and not all(c.passed for c in claims):
        return 1
    return 0
