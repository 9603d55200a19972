"""The `imitation-ros` command line: :mod:`imitation_ros.cli.main` and one module per command."""
