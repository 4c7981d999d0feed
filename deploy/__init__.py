"""Starting and connecting processes: the ``labyrinth`` command line and the
wiring of roles. No algorithm lives here."""
