"""The ``gsg`` command line. One module per subcommand; see main.py for how they are found."""
