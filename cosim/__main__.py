"""``python -m cosim`` is the ``cosim`` command (used by the runtime to start node processes).

A launched node process (``cosim node ... --parent-pid P``) starts without the typer CLI
(:mod:`cosim.runtime.node_main`); every other command line goes to :mod:`cosim.cli`.
"""

import sys

from cosim.runtime.node_main import main_launched

status = main_launched(sys.argv[1:])
if status is None:
    from cosim.cli import main

    main()
else:
    sys.exit(status)
