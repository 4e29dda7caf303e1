"""python -m rpgpe.worker: serve Python environments to a coordinator.

    python -m rpgpe.worker --coordinator 127.0.0.1:50051 --processes 2 \
        --env rpgpe.envs.lq:LQ --env pendulum=rpgpe.envs.pendulum:Pendulum

Each --env is MODULE:ATTR or NAME=MODULE:ATTR, ATTR an rpgpe.Environment (its
name is used unless NAME is given) or a Gymnasium-API class or factory (then
NAME, default ATTR). Each --gym is ID or NAME=ID, a Gymnasium id made with
gymnasium.make and described by rpgpe.gymnasium_env (its episode limit as the
horizon, discount 1, observation bounds, actions clipped to a Box or the argmax
of a Discrete's n outputs). SIGTERM or SIGINT stops the worker: chunks in flight get
--grace seconds to finish, then the session ends. Exit code 0 after a stop,
1 when a rollout process died (other than one killed for running past the
rollout budget, which the pool replaces), 2 for bad flags.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import signal
import sys
import threading
from typing import Any, Optional, Sequence

from rpgpe._environment import Environment


def _load(spec: str) -> tuple[str, Any]:
    name: Optional[str] = None
    if "=" in spec:
        name, spec = spec.split("=", 1)
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"--env: need MODULE:ATTR or NAME=MODULE:ATTR, got '{spec}'")
    value = getattr(importlib.import_module(module_name), attr)
    if isinstance(value, Environment):
        if name and name != value.name:
            value = dataclasses.replace(value, name=name)
        return value.name, value
    return name or attr, value


def _load_gym(spec: str) -> tuple[str, Any]:
    """--gym [NAME=]ID: rpgpe.gymnasium_env(ID) (gymnasium.make), named NAME (default ID)."""
    name, sep, env_id = spec.partition("=")
    if not sep:
        name, env_id = "", spec
    if not env_id:
        raise ValueError(f"--gym: need ID or NAME=ID (a Gymnasium id), got '{spec}'")
    from rpgpe._gymnasium import gymnasium_env

    env = gymnasium_env(env_id, name=name or None)
    return env.name, env


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rpgpe.worker", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--coordinator", default=None, help="HOST:PORT (default "
                        "$RPGPE_COORDINATOR or 127.0.0.1:50051)")
    parser.add_argument("--env", action="append", default=[], metavar="[NAME=]MODULE:ATTR")
    parser.add_argument("--gym", action="append", default=[], metavar="[NAME=]ID",
                        help="a Gymnasium environment by id (rpgpe.gymnasium_env: its episode "
                             "limit, bounds, clipped or discrete actions)")
    parser.add_argument("--processes", type=int, default=None,
                        help="rollout processes (default: the CPUs this process may use)")
    parser.add_argument("--name", default=None, help="name shown by `rpgpe workers`")
    parser.add_argument("--auth-token-file", default=None)
    parser.add_argument("--tls-ca", default=None)
    parser.add_argument("--tls-cert", default=None)
    parser.add_argument("--tls-key", default=None)
    parser.add_argument("--tls-server-name", default=None)
    parser.add_argument("--grace", type=float, default=5.0)
    parser.add_argument("--log-format", choices=("text", "json"), default="text",
                        help="text (one sanitized line per message) or json (one object per "
                        "line: time, level, daemon, pid, message), as the C++ daemons")
    parser.add_argument("--metrics-listen", default=None, metavar="HOST:PORT",
                        help="serve Prometheus metrics (GET /metrics) there, the C++ worker's "
                        "names; loopback only unless TLS (then HTTPS with --tls-cert and "
                        "--tls-key) or --insecure, as for the C++ worker (port 0: a free one)")
    parser.add_argument("--metrics-port-file", default=None,
                        help="write the bound metrics port to this file once serving")
    parser.add_argument("--mtls", action="store_true",
                        help="--metrics-listen: require client certificates signed by --tls-ca")
    parser.add_argument("--insecure", action="store_true",
                        help="allow --metrics-listen on a non-loopback address (plaintext)")
    args = parser.parse_args(argv)
    from rpgpe import _logs

    _logs.set_up(args.log_format)

    from rpgpe._worker import Worker
    from rpgpe.client import TlsOptions

    try:
        if not args.env and not args.gym:
            raise ValueError("give at least one --env [NAME=]MODULE:ATTR or --gym [NAME=]ID")
        envs = dict(_load(s) for s in args.env)
        for spec in args.gym:
            gym_name, env = _load_gym(spec)
            if gym_name in envs:
                raise ValueError(f"--gym {spec}: environment '{gym_name}' is given twice")
            envs[gym_name] = env
        tls = None
        if args.tls_ca or args.tls_cert or args.tls_key or args.tls_server_name:
            tls = TlsOptions(ca=args.tls_ca, cert=args.tls_cert, key=args.tls_key,
                             server_name=args.tls_server_name)
        worker = Worker(envs, coordinator=args.coordinator, processes=args.processes,
                        name=args.name, tls=tls, token_file=args.auth_token_file)
        metrics_server = None
        if args.metrics_listen:
            from rpgpe import _metrics

            metrics_server = _metrics.serve(worker.metrics, args.metrics_listen,
                                            token=worker._token or None, insecure=args.insecure,
                                            tls_cert=args.tls_cert, tls_key=args.tls_key,
                                            tls_ca=args.tls_ca, mtls=args.mtls)
            if args.metrics_port_file:
                tmp = args.metrics_port_file + ".tmp"
                with open(tmp, "w") as f:
                    f.write(f"{metrics_server.server_address[1]}\n")
                os.replace(tmp, args.metrics_port_file)
    except Exception as e:  # bad flags: a clear message, exit 2
        print(f"rpgpe.worker: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    thread = threading.Thread(target=worker.run, name="rpgpe-session")
    thread.start()
    while not stop.wait(0.5):
        if not thread.is_alive():
            print(f"rpgpe.worker: {worker.fatal or 'the session thread ended'}", file=sys.stderr)
            return 1
    worker.stop(args.grace)
    thread.join()
    return 1 if worker.fatal else 0


if __name__ == "__main__":
    sys.exit(main())
