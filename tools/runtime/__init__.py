"""The HIL runtime: what puts nodes on a bus and runs them.

* ``schedulers``: lockstep, real time, and real time locked to the input frame; they own the clock
  and measure the latencies;
* ``bus``: opening a python-can bus from the standard options, the embedded hub as the fallback;
* ``assembly``: building the ECU and plant nodes, and serving one node as a process;
* ``timing``: latency and CPU statistics;
* ``interruption``: SIGINT, SIGTERM and SIGHUP as a request to stop on a full step; children that
  do not outlive their parent;
* ``transports``: the embedded hubs between processes (``etvhub``, python-can-remote).
"""
