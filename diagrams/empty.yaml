# The station with no objects: robot, gripper, table and cameras. Used by physics and perception tests.
name: empty
task: none
time_step: 0.001
objects: []
