<?xml version="1.0"?>
<package format="2">
  <name>manip_system</name>
  <version>0.1.0</version>
  <description>
    manip_system models: primitive-geometry iiwa14 and WSG-like gripper (fallback when Drake's
    drake_models package is unavailable), and trained checkpoints.
  </description>
  <maintainer email="manip_system@example.invalid">manip_system</maintainer>
  <license>BSD-3-Clause</license>
</package>
