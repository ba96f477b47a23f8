"""``python -m tinydrive.cli``: the console script."""

from tinydrive.cli import main

main()
