# Bottle on a tray: grasp a bottle by its cap and stand it upright on the tray.
name: bottle_on_tray
task: bottle_on_tray
time_step: 0.002
objects:
  - name: bottle
    family: bottle
    seed: 0
    split: seen
    pose: {xyz: [0.52, -0.22, 0.0], rpy: [0.0, 0.0, 0.0]}
  - name: tray
    family: tray
    seed: 0
    split: seen
    fixed: true
    pose: {xyz: [0.55, 0.24, 0.0], rpy: [0.0, 0.0, 0.0]}
