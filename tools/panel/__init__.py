"""``etv-hil panel``: drive the throttle, inject faults and watch the ECU live in a browser."""
