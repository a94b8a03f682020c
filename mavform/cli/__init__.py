"""``mavform``: the command line (DESIGN §6).

    mavform demo        fleet + supervisor on loopback, the paper's scenario, a run folder   (demo.py)
    mavform supervise   the supervisor alone, against a running fleet (``mavform-sitl``)       (supervise.py)
    mavform reproduce   the paper's Section 5 offline (no sockets): proposed and both baselines (reproduce.py)
    mavform synthesize  the gains (LMIs with Clarabel) and their independent verification      (synthesize.py)
    mavform campaign    Monte Carlo draws of a scenario family on Dask: a Parquet table, a report (campaign.py)
    mavform cache       the gains cache: ``path`` prints its folder, ``clear`` empties it         (here)

The option sets and the one scenario loader are in ``options.py``, the run folder in ``runfolder.py``, the live
status block in ``live.py``. Every user error — a bad option, a bad scenario, a port in use, a supervisor that
finds no fleet — is one line on stderr and exit code 2; never a traceback.
"""

from __future__ import annotations

import os
import sys


def _single_threaded_blas() -> None:
    """Our matrices are small (≤ 100 × 100): BLAS threads only add contention on a loaded machine (a 100 × 100
    SVD takes 2 ms single-threaded and 15-120 ms with OpenBLAS's default threads on 2 busy cores). A user's
    own OPENBLAS_NUM_THREADS / OMP_NUM_THREADS wins. Must run before numpy is imported."""
    if "numpy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        os.environ.setdefault("OMP_NUM_THREADS", "1")


_single_threaded_blas()      # here, before the subcommands below import numpy (the console script imports us first)

try:                         # Ctrl-C while the command starts (numpy, the subcommands load): no traceback
    import asyncio  # noqa: E402

    from mavform import gaincache  # noqa: E402
    from mavform.cli import campaign, demo, keygen, reproduce, supervise, synthesize  # noqa: E402
    from mavform.cli.options import CACHE_HELP, OneLineParser, add_command  # noqa: E402
    from mavform.errors import MavformError  # noqa: E402
except KeyboardInterrupt:
    sys.stderr.write("mavform: interrupted\n")
    raise SystemExit(130) from None

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def build_parser() -> OneLineParser:
    parser = OneLineParser(
        prog="mavform",
        description="MAVLink SITL-in-the-loop formation control: the DET fault-tolerant prescribed-performance "
                    "scheme flying a fixed-wing MAVLink fleet.",
        epilog=f"Start with `mavform demo`. The fleet alone is `mavform-sitl`. The {CACHE_HELP}.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in (demo, supervise, reproduce, synthesize, campaign, keygen):
        command.add_parser(sub)
    _add_cache_parser(sub)
    return parser


def _add_cache_parser(sub) -> None:
    p = add_command(sub, "cache", help="the gains cache: print its folder, or clear it",
                    description=f"The {CACHE_HELP}. An entry is one file gains-<sha256>.json; a corrupt one is "
                                "solved again and overwritten. --no-cache on reproduce, supervise and demo solves "
                                "without the cache.")
    p.add_argument("action", choices=("path", "clear"), metavar="{path,clear}",
                   help="path: print the cache folder; clear: remove every entry")
    p.set_defaults(func=_cache)


def _cache(ns) -> int:
    if ns.action == "path":
        print(gaincache.cache_dir())
        return 0
    removed = gaincache.clear()
    print(f"mavform cache: removed {removed} entr{'y' if removed == 1 else 'ies'} from {gaincache.cache_dir()}")
    return 0


def _leaves(group: BaseExceptionGroup) -> list[BaseException]:
    out = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out


def _user_error(exc: BaseException) -> bool:
    """An error the user can act on (bad input, a port in use, no fleet): reported in one line."""
    return isinstance(exc, (MavformError, OSError))


def _message(exc: BaseException | str) -> str:
    """What to tell the user: an OSError's own text without Python's ``[Errno N]`` prefix (its file kept)."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror + (f": {exc.filename}" if exc.filename else "")
    return str(exc)


def _fail(command: str | None, exc: BaseException | str) -> int:
    print(f"mavform{' ' + command if command else ''}: error: {' '.join(_message(exc).split())}", file=sys.stderr)
    return EXIT_USAGE


def main(argv: list[str] | None = None) -> int:
    _single_threaded_blas()
    parser = build_parser()
    ns = parser.parse_args(argv)
    if not getattr(ns, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(ns.func(ns) or 0)
    except BrokenPipeError:                      # the reader went away (`mavform synthesize | head`): not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # no second error at interpreter exit
        return 0
    except (MavformError, OSError) as exc:
        return _fail(ns.command, exc)
    except MemoryError as exc:                   # a run too long to hold (reproduce --duration 1e12: 364 TiB)
        return _fail(ns.command, f"out of memory ({exc or 'MemoryError'}); a shorter --duration "
                                 f"(scenario.duration_s) or fewer followers needs less")
    except BaseExceptionGroup as group:          # an error raised inside a TaskGroup (supervise, demo)
        errors = [e for e in _leaves(group) if not isinstance(e, asyncio.CancelledError)]
        if not errors or not all(_user_error(e) for e in errors):
            raise
        return _fail(ns.command, errors[0])
    except KeyboardInterrupt:
        print(f"mavform {ns.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
