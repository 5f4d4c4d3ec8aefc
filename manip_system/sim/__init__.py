"""Scenarios, robot and object models, the Drake station, cameras and perception (pydrake; never torch)."""
