"""Running scenarios and writing run folders.

* ``processes``: the hub, ECU and plant as processes, the bench here (``etv-hil run``, ``demo``);
* ``in_process``: the same three nodes in one thread on python-can's virtual bus;
* ``folder``: the run folder (signals, metrics, figures) both write;
* ``experiment``: the paper's experiment, its baselines and comparison (``etv-hil demo``);
* ``suite``: every controller on every scenario, in a process pool (``etv-hil compare``);
* ``pool``: many independent jobs here, in a process pool or on any executor (``compare``, ``campaign``).
"""
