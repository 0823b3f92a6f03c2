"""The virtual ECU, layered as throttle-control firmware.

* ``control``: the control-task interface (inputs in, outputs out; no I/O, no clock);
* ``pid`` (and, later, the FFTC): control laws behind that interface;
* ``application``: the throttle control task: sensing, target clamp, safety checks, operating mode;
* ``com``: the ECU's signals on the DBC's frames (through the shared COM layer ``dbc.com``);
* ``node``: the ECU as a node for the lockstep and real-time schedulers of ``tools.runtime``.
"""
