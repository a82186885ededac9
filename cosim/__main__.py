"""``python -m cosim`` is the ``cosim`` command (used by the runtime to start node processes)."""

from cosim.cli import main

main()
