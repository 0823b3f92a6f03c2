"""The HIL infrastructure: bus access, schedulers, loopback hub, test bench, scenarios, the CLI."""
