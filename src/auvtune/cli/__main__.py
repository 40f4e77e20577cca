"""``python -m auvtune.cli``: the ``auvtune`` command."""

from . import main

main(program=True)
