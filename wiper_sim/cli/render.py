"""`wiper-sim render SCENARIO --out DIR`: the gripper camera's and the overview camera's PNGs."""

from __future__ import annotations

from pathlib import Path

from wiper_sim.cli.common import load, scenario_args


def add_command(sub) -> None:
    p = sub.add_parser("render", help="write the gripper camera's and the overview camera's PNGs")
    scenario_args(p)
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_render)


def cmd_render(args) -> int:
    scenario = load(args)
    from wiper_sim.app.render import render_views

    for path in render_views(scenario, Path(args.out)):
        print(path)
    return 0
