"""The fixed-point control task as C firmware, generated from the Python fixed-point law.

* ``generate``: the C sources (the template in ``c/`` and the calibration's constant table);
* ``native``: the sources compiled into the user cache and run through ctypes (``--arith c``).
"""
