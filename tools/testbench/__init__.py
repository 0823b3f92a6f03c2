"""The test bench: the node that drives a scenario (``node``), its recorder (``recorder``) and the
scenario files (``scenario``, built-in ones in ``scenarios/``)."""
