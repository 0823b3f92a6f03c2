"""The HIL infrastructure around the two nodes, by role.

* ``cli``: the ``etv-hil`` command line, one module per subcommand;
* ``runtime``: schedulers, bus opening, node assembly and the embedded hubs (``transports``);
* ``testbench``: the bench node, its recorder and the scenario files;
* ``runs``: running a scenario across processes or in one, the run folder, the paper's experiment;
* ``analysis``: metrics and figures from the recorded signals;
* ``design``: the certified LMI design and the calibrations it writes (the one plant -> ECU bridge);
* ``checks``: the fuzz soak and the benchmark.

Nothing in ``ecu`` or ``plant_emulator`` imports from here: the nodes are driven, they drive nothing.
"""
