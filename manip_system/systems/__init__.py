"""manip_system.systems."""
