"""The nodes, one module each; each has a ``main()`` (the console script of its name)."""
