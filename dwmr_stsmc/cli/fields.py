"""``dwmr fields``: every field of the run configuration that ``--set NAME=VALUE`` sets.

One line per field: its qualified name (``section.name``; the name alone is enough where it
is unique), default, range and meaning -- the trajectory's options, the controller's gains
and limits, the Powerbot's physical parameters, the uncertainties and the run's own.
"""

from __future__ import annotations

import argparse

from dwmr_stsmc.analysis.strict_json import dumps
from dwmr_stsmc.core.run_config import FIELDS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--section", choices=sorted({f.section for f in FIELDS.values()}),
                        help="only the fields of one section")
    parser.add_argument("--json", action="store_true", help="print them as JSON")


def _ambiguous() -> set[str]:
    names = [f.name for f in FIELDS.values()]
    return {n for n in names if names.count(n) > 1}


def run(args: argparse.Namespace) -> int:
    chosen = [f for f in FIELDS.values() if args.section in (None, f.section)]
    if args.json:
        print(dumps({f.qualified: {"default": f.spec.default, "range": f.spec.range_text,
                                   "description": f.spec.description} for f in chosen},
                    indent=2))
        return 0
    ambiguous = _ambiguous()
    width = max(len(f.qualified) for f in chosen)
    for f in chosen:
        print(f"{f.qualified:{width}}  {f.spec.default!s:>10}  {f.spec.range_text:22}  "
              f"{f.spec.description}")
    print(f"\n{len(chosen)} fields; `--set NAME=VALUE` takes the name without its section "
          f"where it is unique (all but {', '.join(sorted(ambiguous))}).")
    return 0
