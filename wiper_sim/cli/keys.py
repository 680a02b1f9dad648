"""`wiper-sim keys`: every scenario key with its default, unit, allowed values and meaning."""

from __future__ import annotations

from wiper_sim.config import schema_keys


def add_command(sub) -> None:
    p = sub.add_parser("keys", help="list every scenario key with its default, unit and range")
    p.set_defaults(func=cmd_keys)


def cmd_keys(args) -> int:
    for key, f in schema_keys().items():
        meta = f.metadata
        allowed = ", ".join(map(str, meta["choices"])) if meta.get("choices") else (
            f"[{meta['lo']:g}, {meta['hi']:g}]" if meta.get("lo") is not None and meta.get("hi") is not None else "")
        default = f.default if f.default is not None else "unset"
        print(f"{key:32s} {str(default):>10s} {meta.get('unit', ''):8s} {allowed:28s} {meta.get('doc', '')}")
    return 0
