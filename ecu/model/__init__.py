"""The ECU's own model of its throttle: the data sheet values (``throttle``), the T-S model built
from them (``ts_model``) and the LMIs that certify the design on it (``lmi``)."""
