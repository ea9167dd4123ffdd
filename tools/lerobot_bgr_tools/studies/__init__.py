"""The studies behind ``benchmarks/``: each module is one measurement script's code (its ``main()`` parses the
script's flags), importable and tested as a module; ``benchmarks/<name>.py`` only runs its ``main()``."""
