"""The design step, the one bridge from a plant profile to an ECU calibration.

* ``tuning``: the data sheet copied into the ECU's model, the safety values, the PID's tuning and
  the FFTC's settings;
* ``synthesis``: the T-S model's certified LMI synthesis of the FFTC gains (cvxpy, Clarabel);
* ``export``: the calibration file, its C header and the design report;
* ``store``: shipped calibrations, the user's cache, and designing on first use.
"""
