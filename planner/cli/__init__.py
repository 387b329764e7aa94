"""The `planner` command line: thin commands that parse, delegate to one function, and print.

Every user mistake ends in one line on stderr and exit code 2, never a traceback.
`parser` builds the arguments, `commands` holds one function per command, `errors` says which
exceptions are the user's (exit 2) and which a failed flight (exit 1).
"""

from __future__ import annotations

import os
import sys

from planner.cli.errors import EXIT_FLIGHT, EXIT_USAGE, USER_ERRORS, _flight_errors, _user_errors
from planner.cli.parser import build_parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "episodes", None) is not None and args.episodes < 1:
        parser.error("--episodes must be at least 1")
    from planner.search.solver import SolverTimeout

    try:
        return args.func(args)
    except SolverTimeout as exc:
        print(
            f"planner: error: {exc}; the beam search (`--policy beam`, `--method beam`) gives "
            "the best G it finds",
            file=sys.stderr,
        )
        return EXIT_USAGE
    except USER_ERRORS as exc:  # first: the full list imports torch and rerun, seconds for one line
        print(f"planner: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except _user_errors() as exc:
        print(f"planner: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except _flight_errors() as exc:
        print(f"planner: flight failed: {exc}", file=sys.stderr)
        return EXIT_FLIGHT
    except KeyboardInterrupt:
        print("planner: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `planner scenarios | head`: the reader left, nothing to report
        sys.stdout = open(os.devnull, "w")
        return 0
