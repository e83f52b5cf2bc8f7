"""``python -m passivebot``: the command line (see :mod:`passivebot.cli`)."""

from passivebot.cli import main

main()
