"""The subcommands of ``fourws``, one module each (:data:`fourws.apps.cli.COMMANDS` lists them).

Every module has

* ``add_arguments(parser)``: the subcommand's options. Its module-level imports are
  fourws's core modules at most (:mod:`fourws.envs`, :mod:`fourws.rl.constants`, ...), so
  that ``fourws COMMAND --help`` never loads torch, stable-baselines3, Ray or onnx;
* ``run(args) -> int``: imports the library function that does the work, runs it,
  prints its results and returns the exit status. Errors the library raises for bad
  input (ValueError, OSError, ImportError for a missing extra) become one line
  ``fourws COMMAND: error: ...`` on stderr and exit status 2
  (:func:`fourws.apps.commands.common.error`).

The library (:mod:`fourws.rl` and below) neither prints nor exits; what it reports as
it goes is logged, and :func:`fourws.apps.commands.common.show_log` prints it.
"""
