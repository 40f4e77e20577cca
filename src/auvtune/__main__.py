"""``python -m auvtune``: the ``auvtune`` command (the same entry point)."""

from _auvtune_entry import main

if __name__ == "__main__":
    main()
