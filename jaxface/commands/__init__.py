"""One module per ``jaxface`` command: each defines ``add_parser(subparsers)`` (built from
:mod:`jaxface.registry` alone, importing nothing heavy) and ``run(args)`` (which imports what
the command computes with). :mod:`jaxface.cli` only assembles them, in the order of
``COMMANDS`` (the order of ``jaxface --help``)."""

#: the commands' modules, in the order of the help
COMMANDS = ("reconstruct", "solve", "retarget", "demo", "regions", "synth", "evaluate",
            "convert", "label", "check", "rig", "render", "report", "export", "batch", "info")
