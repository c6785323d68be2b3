"""The ``dwmr`` command: ``main`` (the entry point and its lazy registry of subcommands)
and one module per subcommand with ``add_arguments(parser)`` and ``run(args) -> int``;
``options`` holds the options several share; ``bench`` the benchmarks."""
