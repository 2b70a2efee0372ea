"""``radiosity-usd batch CONFIG``: bake every job of a TOML batch configuration (pipelines/README.md).

Exit codes: 0 every job baked or up to date, 1 a job failed (or a bad
configuration), 130 interrupted (Ctrl-C; finished outputs are kept, nothing
partial is left, the next run resumes).
"""

from __future__ import annotations

import json
import sys


def _workers(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}")
    return v


def add_parser(subparsers):
    b = subparsers.add_parser("batch", help="bake every input of a TOML batch configuration, in parallel")
    b.add_argument("config", help="batch configuration (TOML, see pipelines/README.md)")
    b.add_argument("--workers", type=_workers, default=None,
                   help="local worker processes (default: CPU count, at most the job count; 0: in this process)")
    b.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask distributed cluster at ADDRESS (e.g. tcp://host:8786) instead; "
                        "needs the dask extra and the same file paths on every worker")
    b.add_argument("--force", action="store_true", help="bake every job even when its output is up to date")
    b.add_argument("--json", action="store_true", help="print the report as JSON on stdout (progress lines on stderr)")
    b.add_argument("--report", metavar="PATH", help="also write the JSON report to PATH")
    b.add_argument("-v", "--verbose", action="store_true", help="per-job start, worker warm-up and per-shot lines")
    b.add_argument("-q", "--quiet", action="store_true", help="print nothing but failures and errors")
    return b


def run(args) -> int:
    from ..batch import Interrupted, load_config, run_batch, write_report
    from .progress import BatchProgress, choose_mode, describe_record

    if args.scheduler and args.workers is not None:
        from ..errors import SchemaError

        raise SchemaError("give --workers (local processes) or --scheduler (a Dask cluster), not both")
    config = load_config(args.config)
    mode = choose_mode(sys.stderr, plain=args.json)
    progress = None if args.quiet else BatchProgress(len(config.jobs), mode=mode, verbose=args.verbose)

    def on_event(ev):
        if progress is not None:
            progress(ev)
        elif ev[0] == "done" and ev[1]["status"] == "failed":
            print(describe_record(ev[1]), file=sys.stderr)

    interrupted = False
    try:
        rep = run_batch(config, workers=args.workers, scheduler=args.scheduler, force=args.force,
                        verbose=args.verbose, on_event=on_event)
    except Interrupted as e:
        rep, interrupted = e.report, True
    finally:
        if progress is not None:
            progress.close()
    if args.report:
        write_report(rep, args.report)
    c = rep["counts"]
    if args.json:
        print(json.dumps(rep, default=float))
    elif not args.quiet:
        print(f"{rep['jobs_total']} jobs in {rep['time_s']:.1f} s ({rep['executor']}): baked {c['baked']}, "
              f"skipped {c['skipped']} (up to date), failed {c['failed']}, cancelled {c['cancelled']}")
    if interrupted:
        print("radiosity-usd: interrupted; the next run resumes where this one stopped", file=sys.stderr)
        return 130
    return 0 if rep["ok"] else 1
