"""The ECU's diagnostics, beside its COM layer (the control task stays pure):

* ``etv_diagnostics.toml`` and ``description``: the DTCs, data identifiers, records, timing and
  security, in one place a tester can load too;
* ``dtc_memory``: the DTC status bits (ISO 14229-1 Annex D), snapshots, counters, aging;
* ``monitors``: what a control step tells the memory and the data identifiers;
* ``nvm``: the memory's file, written atomically;
* ``uds_server``: the UDS services (ISO 14229-1), bytes in, bytes out;
* ``stack``: all of it on the node's frames over ISO-TP (ISO 15765-2), bounded per control period.
"""
