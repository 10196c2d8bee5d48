"""The fleet subcommands, registered by :func:`add_parsers` (``app/cli.py`` calls it)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def cmd_router(args: argparse.Namespace) -> int:
    from app.fleet.router import serve

    return serve(list(args.listen or []), args.config)


def cmd_dashboard(args: argparse.Namespace) -> int:
    from app.fleet.dashboard import serve

    return serve(args.listen, list(args.connect or []), args.config)


def cmd_certs(args: argparse.Namespace) -> int:
    from app.fleet.certs import make_certs, parse_robots

    robots = parse_robots(args.robots)
    hosts = [h.strip() for h in args.router_hosts.split(",") if h.strip()]
    written = make_certs(
        Path(args.out), robots, hosts, [args.listen], [args.connect or args.listen]
    )
    print(f"uvd fleet certs: {len(written)} files in {Path(args.out).resolve()}")
    for p in written:
        if p.suffix == ".json5":
            print(f"  {p.name}")
    return 0


def cmd_fleet_sim(args: argparse.Namespace) -> int:
    from app.fleet.sim import run

    return run(
        args.n, args.rate, args.duration, args.site, list(args.connect or []), args.zenoh_config
    )


def add_parsers(sub: Any) -> None:
    r = sub.add_parser("router", help="a Zenoh router for a fleet (TLS, access control)")
    r.add_argument("--listen", action="append", help="endpoint, e.g. tcp/127.0.0.1:7447 (repeat)")
    r.add_argument("--config", help="Zenoh JSON5 config (TLS, access control), e.g. router.json5")
    r.set_defaults(fn=cmd_router)

    d = sub.add_parser("dashboard", help="the fleet's web page, fed by Zenoh")
    d.add_argument("--listen", default="127.0.0.1:8080", help="HOST:PORT (default 127.0.0.1:8080)")
    d.add_argument("--connect", action="append", help="a router's endpoint (repeat)")
    d.add_argument("--config", help="YAML laid over config/default.yaml (status.*)")
    d.set_defaults(fn=cmd_dashboard)

    f = sub.add_parser("fleet", help="fleet administration")
    fs = f.add_subparsers(dest="fleet_command", required=True, parser_class=type(f))
    c = fs.add_parser("certs", help="a CA, router/robot/dashboard certificates, Zenoh configs")
    c.add_argument("--out", required=True, help="output folder")
    c.add_argument("--robots", required=True, help="site/name,site/name,...")
    c.add_argument(
        "--listen",
        default="tls/127.0.0.1:7447",
        help="router.json5's endpoint (default %(default)s)",
    )
    c.add_argument("--connect", help="the clients' endpoint (default: --listen)")
    c.add_argument(
        "--router-hosts",
        default="127.0.0.1,localhost",
        help="names and addresses in the router's certificate (default %(default)s)",
    )
    c.set_defaults(fn=cmd_certs)

    s = sub.add_parser("fleet-sim", help="N light status publishers (no arm), for benchmarks")
    s.add_argument("n", type=int, help="how many robots")
    s.add_argument("--rate", type=float, default=20.0, help="Hz per robot (default 20)")
    s.add_argument("--duration", type=float, help="seconds (default: until SIGINT)")
    s.add_argument("--site", default="sim", help="their site name (default sim)")
    s.add_argument("--connect", action="append", help="a router's endpoint (repeat)")
    s.add_argument("--zenoh-config", help="Zenoh JSON5 config (TLS)")
    s.set_defaults(fn=cmd_fleet_sim)
