"""The entry point of the ``icrsync`` console script and of ``python -m icrsync_cli``.

It installs the SIGINT/SIGTERM handlers before anything heavy is imported (click,
numpy, scipy and the package's own modules take most of a second): a signal during
start-up is then one line and exit 130/143, not a ``KeyboardInterrupt`` traceback or
a death by SIGTERM. Only the standard library's ``signal`` is imported first.
"""

import os
import sys

from icrsync_cli import stopping

# At import: the console script imports this module, then calls main().
stopping.install()


def main() -> None:
    """Import the command line (a signal meanwhile exits 130/143) and run it."""
    try:
        stopping.arm()  # a signal since the handlers went in raises here, inside the try
        from icrsync_cli.cli import main as command_line
    except stopping.Interrupted as err:
        # No run has started: there is nothing to finish or to log.
        try:
            sys.stderr.write("icrsync: interrupted\n")
            sys.stderr.flush()
        finally:
            os._exit(err.exit_code)  # noqa: B012 - no half-imported module may run on
    command_line()


if __name__ == "__main__":
    main()
