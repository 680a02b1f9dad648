"""wiper-sim: the command line, one module per command.

    wiper-sim run SCENARIO [--set KEY=VALUE ...] [--seed N] [--out DIR] [--video PATH] [--record LOG]
    wiper-sim sweep SCENARIO [--set ...] [--workers N] [--ray [ADDRESS]] --out DIR
    wiper-sim render SCENARIO [--set ...] --out DIR
    wiper-sim replay LOG [--out DIR] [--twin]
    wiper-sim keys

Bad input (a missing or malformed scenario, an unknown key, a value out of range) prints one line naming the
file, the key, the value and what is allowed, and exits with status 2 without writing anything.
"""

from __future__ import annotations

import argparse
import sys

from wiper_sim.cli import keys, render, replay, run, sweep
from wiper_sim.cli.common import EXIT_BAD_INPUT, EXIT_INTERRUPTED
from wiper_sim.config import ScenarioError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wiper-sim", description="MuJoCo digital twin of the Active Vapor wiper")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in (run, render, keys, sweep, replay):
        command.add_command(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ScenarioError as exc:
        print(f"wiper-sim: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("wiper-sim: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
