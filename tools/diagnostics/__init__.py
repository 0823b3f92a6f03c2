"""The tester's side of the ECU's diagnostics: udsoncan's client configured from the ECU's
diagnostic description (``tester``), on a python-can bus or on a test's loop
(``tools.testing.uds``), the ``etv-hil diag`` commands (``tools.cli.diag``)."""
