"""User interface: property group, operators, panel. Each module exports CLASSES."""
