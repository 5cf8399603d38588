"""One module per ``jaxface`` command: each defines ``add_parser(subparsers)`` (built from
:mod:`jaxface.registry` alone, importing nothing heavy) and ``run(args)`` (which imports what
the command computes with). ``jaxface.cli`` only assembles them."""
