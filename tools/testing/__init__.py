"""Writing HIL tests: the loop a test drives (``loop.HilLoop``) and the pytest plugin that brings it
up (``plugin``, registered as the ``pytest11`` entry point ``etv_hil``)."""
