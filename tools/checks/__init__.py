"""Checks of the whole system beyond the tests: the fuzz soak (``soak``) and the benchmark
(``benchmark``, the ``etv-hil bench`` command)."""
