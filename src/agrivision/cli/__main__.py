"""``python -m agrivision.cli``: the same as the ``agrivision`` console script."""

from agrivision.cli import main

main()
