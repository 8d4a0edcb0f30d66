"""`stimnav serve`: the browser app (viser) for a whole session."""

from __future__ import annotations

# deferred imports: every subcommand module is imported to build the parser (app.cli.build_parser),
# so each command loads its rooms (numpy, trimesh, Pinocchio, viser...) only when it runs.

import argparse
import threading


def add_parser(sub) -> None:
    p = sub.add_parser("serve", help="run the browser app: plan, register and drive the robot from a web page")
    p.add_argument("--subject", default="colin27", help="built-in subject name or subject folder (default: colin27)")
    p.add_argument("--robot", default=None, help="kim2016, zorn2012 or najafi2009 (default: the one that suits --tool)")
    p.add_argument("--tool", choices=("coil", "transducer"), default=None, help="TMS coil or TUS transducer (default: transducer)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; 0 picks a free one)")
    p.add_argument("--session", default=None, help="session folder to resume or create (default: sessions/SUBJECT)")
    p.add_argument("--token", default=None, help="access token browsers must give (default: a new one when --host is not loopback; none on loopback)")
    p.add_argument("--environment-map", action="store_true", help="image-based lighting (slow first frame without a GPU)")
    p.set_defaults(func=cmd_serve)


def cmd_serve(args: argparse.Namespace) -> int:
    from stimnav.app.server import AppConfig, StimnavApp

    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port {args.port}: give a port number 0-65535")
    from stimnav.app.access import is_loopback, new_token

    token = args.token
    if token is not None and not token.strip():
        raise ValueError("--token is empty; give a token, or leave --token out")
    if token is None and not is_loopback(args.host):
        token = new_token()  # reachable from other machines: nobody gets in without it
    app = StimnavApp(
        AppConfig(
            subject=args.subject, robot=args.robot, tool=args.tool, host=args.host, port=args.port,
            session_dir=args.session, environment_map=args.environment_map, access_token=token,
        )
    )
    resumed = "resumed" if app.session.resumed else "new"
    print(f"stimnav serving {app.subject.name} (robot {app.robot_name}, {app.tool}) at {app.url}", flush=True)
    if token:
        print(f"access token: {token} (the page asks for it; or open {app.url}?token={token})", flush=True)
    print(f"session ({resumed}): {app.session.folder}", flush=True)
    print("press Ctrl-C to stop", flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
    return 0
