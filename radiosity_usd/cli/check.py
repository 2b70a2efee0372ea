"""``radiosity-usd check BAKED``: is the bake stale against its inputs as they are now?

Exit codes: 0 up to date, 3 stale (reasons printed), 1 error.
"""

from __future__ import annotations

STALE = 3


def add_parser(subparsers):
    c = subparsers.add_parser("check", help="tell whether a baked layer is stale against its inputs")
    c.add_argument("input", help="baked USD layer written by radiosity-usd bake")
    return c


def run(args) -> int:
    from ..io.provenance import check_bake

    reasons = check_bake(args.input)
    if reasons:
        for r in reasons:
            print(f"stale: {r}")
        return STALE
    if not getattr(args, "quiet", False):
        print(f"{args.input}: up to date")
    return 0
