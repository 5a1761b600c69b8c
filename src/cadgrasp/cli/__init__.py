"""The ``cadgrasp`` command line: thin adapters from arguments to library calls."""
