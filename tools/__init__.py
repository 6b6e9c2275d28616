"""Development tools (build); importable so tests can call them."""
