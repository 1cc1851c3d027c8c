"""`nanopos reproduce [TABLE…] [--quick] [--json] [-o REPORT.md]`."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from nanopos_tools.cli.ros import CliError


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "reproduce", help="regenerate the thesis tables by simulation, beside the published values",
        description="Run the reproductions of the thesis' tables and print each of our values beside the "
                    "thesis value and their difference; writes a Markdown report.")
    parser.add_argument("tables", nargs="*", metavar="TABLE", help="table ids, e.g. 3.8 4.4 (default: all)")
    parser.add_argument("--quick", action="store_true", help="CI-sized runs (shorter simulations, fewer rows)")
    parser.add_argument("--list", action="store_true", help="list the available tables and exit")
    parser.add_argument("--json", action="store_true", help="the records as one JSON list on stdout")
    parser.add_argument("-o", "--output", help="Markdown report path (default reports/reproduce-<time>.md)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from nanopos_tools.reproduce import available_tables, markdown_report, reproduce, text_table

    if args.list:
        tables = list(available_tables())
        print(json.dumps(tables) if args.json else "\n".join(tables))
        return 0
    try:
        result = reproduce(args.tables or None, quick=args.quick,
                           progress=lambda line: print(line, file=sys.stderr, flush=True))
    except KeyError as error:
        raise CliError(str(error.args[0])) from error
    output = Path(args.output) if args.output else Path("reports") / time.strftime("reproduce-%Y%m%d-%H%M%S.md")
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(markdown_report(result), encoding="utf-8")
    if args.json:
        print(json.dumps([r.as_json() for r in result.records]))
    else:
        print(text_table(result))
    print(f"report: {output}", file=sys.stderr)
    return 1 if result.failures else 0
