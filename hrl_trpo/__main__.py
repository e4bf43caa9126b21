"""``python -m hrl_trpo``: compose the config and run one job (or a ``-m`` sweep)."""

from hrl_trpo.app.cli import main

if __name__ == "__main__":
    main()
