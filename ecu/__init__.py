"""The virtual ECU, layered as throttle-control firmware; it knows the throttle only through its
calibration, as a real ECU does.

* ``laws``: the control laws behind one interface (inputs in, outputs out; no I/O, no clock): the
  FFTC in fixed point and float, the PDC, the PID;
* ``model``: the ECU's own model of its throttle, the T-S model built from it, the LMIs;
* ``calibration``: the calibration file (throttle model, safety values, gains) and its checks;
* ``application``: the throttle control task: sensing, target clamp, named safety checks, mode;
* ``com``: the ECU's signals on the DBC's frames (through the shared COM layer ``dbc.com``);
* ``node``: the ECU as a node the HIL schedulers drive (``tools.runtime``), with no clock of its own.

``DESIGN.md`` holds the design notes the code relies on.
"""
