"""``python -m icrsync_cli`` runs the command line."""

import sys

from icrsync_cli import stopping

# Before anything heavy is imported: a signal during start-up is then one line and
# exit 130/143, not a traceback or a death by SIGTERM.
stopping.install()
try:
    from icrsync_cli.cli import main
except stopping.Interrupted as err:
    sys.stderr.write("icrsync: interrupted\n")
    sys.exit(err.exit_code)

main()
