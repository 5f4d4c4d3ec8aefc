"""manip_system.viz."""
