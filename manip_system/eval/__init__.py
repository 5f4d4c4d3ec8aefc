"""manip_system.eval."""
