"""manip_system.demos."""
