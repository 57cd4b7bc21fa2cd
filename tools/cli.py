"""The `geol1` command line.

Each subcommand lives in its own module exposing `add_arguments(parser)` and `run(args) -> int`;
this table is the one place that lists them. Modules are imported only when their command runs,
so `geol1 --help` stays fast and a heavy dependency (zenoh, viser) loads only where needed.

Bad input (a `ValueError`, which `geol1.config.ConfigError` is, or an `OSError` such as a missing
file) ends a command with one line, `geol1 <command>: error: <message>` (the message names the
field), and exit code 1; `GEOL1_DEBUG=1` shows the traceback instead. Zenoh's errors are turned
into ValueErrors naming the flag or file where the session is configured and opened
(`protocols.zenoh_bus`); one that escapes that is still one line here, not a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys

DEBUG_ENV = "GEOL1_DEBUG"  # "1": let errors raise with their traceback

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "sil": ("geol1.tools.sil", "software-in-the-loop flight: plant + onboard + ground (+ dashboard)"),
    "plant": ("geol1.sim_plant.node", "run the simulated plant process"),
    "onboard": ("geol1.onboard.node", "run the onboard 1 kHz attitude process"),
    "ground": ("geol1.ground.node", "run the ground 125 Hz position process"),
    "hil": ("geol1.tools.hil", "hardware-in-the-loop through register-level Navio2 fakes"),
    "navio2": ("geol1.onboard.hw.cli", "run onboard on a Raspberry Pi + Navio2 (SPI IMU, RCIO PWM)"),
    "router": ("geol1.protocols.router", "run a Zenoh router (for a vehicle on WiFi)"),
    "reproduce": ("geol1.tools.reproduce.cli", "reproduce the paper's numerical section"),
    "bench": ("geol1.tools.bench.cli", "benchmarks: control, transport, sweep, sil"),
    "log": ("geol1.tools.log_cli", "inspect, recover and export MCAP logs"),
    "dashboard": ("geol1.tools.dashboard.cli", "browser dashboard: live flights and MCAP replay"),
}


def available() -> dict[str, tuple[str, str]]:
    """Commands whose module is installed (later issues add the rest)."""
    out = {}
    for name, (mod, help_) in COMMANDS.items():
        try:
            found = importlib.util.find_spec(mod) is not None
        except ModuleNotFoundError:
            found = False
        if found:
            out[name] = (mod, help_)
    return out


def build_parser(commands: dict[str, tuple[str, str]]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="geol1", description="geol1: geometric L1 adaptive control flight stack"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in commands.items():
        sub.add_parser(name, help=help_, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    commands = available()
    parser = build_parser(commands)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in commands:
        if argv and argv[0] not in ("-h", "--help"):
            parser.print_help(sys.stderr)
            print(f"\ngeol1: unknown command {argv[0]!r}", file=sys.stderr)
            return 2
        parser.print_help()
        return 0
    name = argv[0]
    try:  # (Ctrl-C while the command's modules load: exit 130, no traceback)
        module = importlib.import_module(commands[name][0])
        sub = argparse.ArgumentParser(prog=f"geol1 {name}", description=commands[name][1])
        module.add_arguments(sub)
    except KeyboardInterrupt:
        return 130
    args = sub.parse_args(argv[1:])
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `geol1 log info ... | head`: the reader left; nothing to report
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except (ValueError, OSError) as exc:  # bad input (ConfigError is a ValueError): one clear line
        if os.environ.get(DEBUG_ENV) == "1":
            raise
        print(f"geol1 {name}: error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # a zenoh.ZError that protocols.zenoh_bus did not turn into a ValueError
        if type(exc).__name__ != "ZError" or os.environ.get(DEBUG_ENV) == "1":
            raise
        from geol1.protocols.zenoh_bus import zenoh_error

        print(f"geol1 {name}: error: zenoh: {zenoh_error(exc)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
