"""``python -m dsreplay``: the command line (same as the ``dsreplay`` script)."""

from dsreplay.cli.main import main

main()
