"""egonorm_cli: the ``egonorm`` command line, one ``cmd_<name>`` module per subcommand.

:func:`egonorm_cli.cli.main` is the console script; the commands call into
:mod:`egonorm_server` (serve, send, calibrate, client), :mod:`egonorm_core` (retarget,
inspect, characters), :mod:`egonorm_eval` (evaluate) and ``benchmarks`` (bench).
"""
